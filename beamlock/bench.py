"""`beamlock bench`: every policy on every public scenario with the same seeds, side by side,
beside the paper's figures and the error floor of each scenario."""

from __future__ import annotations

import json
import math
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.physics import beam
from beamlock import seeds as seed_stats
from shared.physics.metrics import error_floor, error_stats, loss_db, mean_db
from shared.paths import SCENARIOS
from shared.protocol.policies import NAMES, OPEN_LOOP
from shared.scenario import Scenario, load_scenario

PUBLIC_SCENARIOS = ("paper-m33", "m33-transit", "random-walk", "random-fast", "pointing-error",
                    "leo-xy", "leo-azel", "meo-zenith")
POLICIES = NAMES  # every policy, in shared/protocol/policies.py's order
# The paper's published figures (Galaxies 2025, 13(6), 124, section 3), shown beside the rows they match.
PAPER = {("paper-m33", "rl-paper"): {"mae_deg": 0.0691, "max_deg": 0.12},
         ("random-fast", "rl-paper"): {"mae_deg": 0.11, "max_deg": 0.3}}
# The paper's live Thaicom-4 comparison (section 3.3): mean SNR (dB) of its programmed (TLE) track,
# open loop, and of its RL track; here beside `program` and beside every closed-loop policy.
PAPER_SNR = {"thaicom4": {"open": (24.26, "programmed (TLE) tracking"), "closed": (28.84, "RL tracking")}}
# A dwell whose beam loss is more than this is mostly receiver noise: its SNR cannot be corrected
# back to the peak, so no perfect-pointing figure is given for a row that has one.
MAX_CORRECTABLE_LOSS_DB = 30.0


@dataclass
class Run:
    scenario: str
    policy: str
    seed: int
    summary: dict
    steps: list  # AgentStep records
    beamwidth_deg: float | None = None  # of the scenario's beam: for the perfect-pointing SNR


def run_inprocess(scenario: Scenario, policy: str, seed: int) -> Run:
    from beamlock import inprocess as local

    summary = local.run_inprocess(scenario, policy, seed, session_id=f"bench-{scenario.name}-{policy}-{seed}")
    return Run(scenario.name, policy, seed, summary, summary.pop("_result").steps, scenario.config.sim.beamwidth_deg)


def run_on_stack(session, scenario: Scenario, policy: str, seed: int) -> Run:
    from agent_svc.recorder import read_session
    from beamlock.client import run_track
    from shared.protocol.messages import AgentStep

    summary = run_track(session, scenario.with_seed(seed), policy, seed, show_status=False)
    _, steps, _ = read_session(summary["record"])
    records = [AgentStep(**s) for s in steps]
    return Run(scenario.name, policy, seed, summary, records, scenario.config.sim.beamwidth_deg)


def perfect_snr_db(steps, beamwidth_deg: float | None) -> float | None:
    """The mean SNR the same dwells would have had with zero pointing error: each scored aim dwell's
    measured SNR with the beam's loss at its true pointing error (the simulator's, at the dwell's
    middle) added back, SNR - 10 log10 gain(error).  None without the truth, or if a dwell lost more
    than MAX_CORRECTABLE_LOSS_DB (its SNR is then noise, not the source)."""
    if not beamwidth_deg:
        return None
    values = []
    for s in steps:
        if not s.scored or s.aim_snr_db is None or not math.isfinite(s.aim_snr_db):
            continue
        if s.error_deg is None or not math.isfinite(s.error_deg):
            return None
        loss_db = -10.0 * math.log10(max(beam.gain(s.error_deg, beamwidth_deg), 1e-300))
        if loss_db > MAX_CORRECTABLE_LOSS_DB:
            return None
        values.append(s.aim_snr_db + loss_db)
    return float(np.mean(values)) if values else None


def paper_snr(scenario: str, policy: str) -> float | None:
    p = PAPER_SNR.get(scenario)
    return None if p is None else p["open" if policy in OPEN_LOOP else "closed"][0]


def aggregate(runs: list[Run]) -> list[dict]:
    """One row per scenario and policy: errors pooled over the seeds' scored steps."""
    rows = []
    keys = sorted({(r.scenario, r.policy) for r in runs}, key=lambda k: (PUBLIC_SCENARIOS.index(k[0])
                  if k[0] in PUBLIC_SCENARIOS else 99, POLICIES.index(k[1]) if k[1] in POLICIES else 99))
    for scen, pol in keys:
        group = [r for r in runs if (r.scenario, r.policy) == (scen, pol)]
        scored = [s for r in group for s in r.steps if s.scored]
        stats = error_stats([s.error_deg for s in scored])
        eff = [r.summary.get("efficiency") for r in group]
        bws = {r.beamwidth_deg for r in group}
        rows.append({"scenario": scen, "policy": pol, "seeds": [r.seed for r in group],
                     **{k: stats[k] for k in ("mae_deg", "max_deg", "rms_deg", "sd_deg")},
                     "mean_snr_db": mean_db([s.aim_snr_db for s in scored]),
                     "perfect_snr_db": perfect_snr_db(scored, bws.pop() if len(bws) == 1 else None),
                     "paper_snr_db": paper_snr(scen, pol),
                     "efficiency": float(np.mean(eff)) if all(e is not None for e in eff) else None,
                     "loss_db": loss_db(float(np.mean(eff))) if all(e is not None for e in eff) else None,
                     "steps": int(np.mean([r.summary["steps"] for r in group])),
                     "wall_s": float(np.mean([r.summary["wall_s"] for r in group])),
                     "phases": sorted({r.summary["phase"] for r in group}),
                     "paper": PAPER.get((scen, pol)),
                     "over_seeds": seed_stats.over_seeds(group)})
        reference = [r for r in runs if (r.scenario, r.policy) == (scen, seed_stats.REFERENCE)]
        if pol != seed_stats.REFERENCE and reference:
            rows[-1]["paired_vs_fit"] = seed_stats.paired(group, reference)
    return rows


def floors(scenarios: dict[str, Scenario]) -> dict[str, dict]:
    out = {}
    for name, sc in scenarios.items():
        s = sc.config.sim
        f = error_floor(s.pointing_error, sc.agent.scan_radius_deg, s.snr_acc, s.beamwidth_deg)
        if s.noise_profile != "paper-additive":
            f["jitter_mae_deg"] = None  # the multiplicative jitter depends on the angles: no single figure
        out[name] = f
    return out


def format_table(rows: list[dict], floor: dict[str, dict]) -> str:
    def f(v, fmt):
        width = int(fmt.split(".")[0] or 0)
        return format(v, fmt) if isinstance(v, (int, float)) and v == v else "-".rjust(width)

    def paper(r):
        p = r["paper"]
        if p:
            return format(p["mae_deg"], ".4f") + " / " + format(p["max_deg"], ".2f")
        return f"SNR {r['paper_snr_db']:.2f}" if r.get("paper_snr_db") is not None else ""

    head = (f"{'scenario':<15} {'policy':<10} {'MAE':>8} {'max':>7} {'eff':>6} {'loss dB':>7} {'RMS':>8} {'SD':>8} "
            f"{'SNR dB':>7} {'SNR@0':>6} {'steps':>5} {'wall s':>6}  paper          floor (jitter / step)")
    lines = [head, "-" * len(head)]
    for r in rows:
        fl = floor.get(r["scenario"], {})
        lines.append(f"{r['scenario']:<15} {r['policy']:<10} {f(r['mae_deg'], '8.4f')} {f(r['max_deg'], '7.3f')} "
                     f"{f(r['efficiency'], '6.3f')} {f(r['loss_db'], '7.2f')} "
                     f"{f(r['rms_deg'], '8.4f')} {f(r['sd_deg'], '8.4f')} {f(r['mean_snr_db'], '7.2f')} "
                     f"{f(r.get('perfect_snr_db'), '6.2f')} {r['steps']:>5} {f(r['wall_s'], '6.1f')}  "
                     f"{paper(r):<14} "
                     f"{f(fl.get('jitter_mae_deg'), '.4f')} / {f(fl.get('per_step_estimate_deg'), '.4f')}")
    lines += ["", "eff: the signal kept, the mean true beam gain over every scan and aim dwell; loss dB: "
                  "-10 log10 eff; SNR@0: the mean SNR of the same aim dwells with perfect pointing "
                  "(bench.perfect_snr_db); paper: MAE / max deg, or mean SNR dB"]
    comparison = format_paper_snr(rows)
    by_seed = seed_stats.format_seeds(rows)
    return "\n".join(lines + ([""] + comparison if comparison else []) + ([""] + by_seed if by_seed else []))


def format_paper_snr(rows: list[dict]) -> list[str]:
    """The paper's live SNR comparison, for the scenarios that reproduce it: each policy's mean aim-dwell
    SNR, what perfect pointing gives on the same dwells, the loss, and the paper's figure."""
    out = []
    for scen, paper in PAPER_SNR.items():
        group = [r for r in rows if r["scenario"] == scen]
        if not group:
            continue
        out += [f"{scen}: mean SNR of the scored aim dwells, dB, beside the paper's live Thaicom-4 figures",
                f"  {'policy':<10} {'measured':>8} {'perfect':>8} {'loss':>6} {'paper':>7}"]
        for r in group:
            loss = (r["perfect_snr_db"] - r["mean_snr_db"]
                    if r.get("perfect_snr_db") is not None and r["mean_snr_db"] is not None else None)
            value, method = paper["open" if r["policy"] in OPEN_LOOP else "closed"]

            def f(v):
                return format(v, "8.2f") if v is not None else f"{'-':>8}"
            out.append(f"  {r['policy']:<10} {f(r['mean_snr_db'])} {f(r.get('perfect_snr_db'))} "
                       f"{(format(loss, '6.2f') if loss is not None else '-'):>6} {value:7.2f}  ({method})")
    return out


def bench(scenarios=PUBLIC_SCENARIOS, policies=POLICIES, seeds: int = 1, stack: bool = False,
          progress: bool = True, endpoint: str | None = None, plots: str | None = None,
          noise_profile: str | None = None, peak_snr_db: float | None = None, timing: str | None = None) -> dict:
    """noise_profile: run every scenario in this profile instead of its own (e.g. paper-multiplicative);
    peak_snr_db: and at this peak SNR (the receiver's on-axis carrier-to-noise) instead of its own;
    timing: and in this timing model ([sim] timing: servo, the axes' rates) instead of its own."""
    # Keyed by the scenario's own name (an argument may be a file path), as the rows are.
    loaded = {sc.name: sc for sc in (load_scenario(_scenario_path(arg)) for arg in scenarios)}
    for sc in loaded.values():
        for w in sc.warnings:  # stale TLE elements, say: once per scenario, whatever the seeds
            print(f"beamlock bench: {sc.name}: warning: {w}", file=sys.stderr)
    sim_changes = {k: v for k, v in (("noise_profile", noise_profile), ("timing", timing)) if v}
    if sim_changes:
        from shared.scenario import replace_sim

        loaded = {name: replace_sim(sc, **sim_changes) for name, sc in loaded.items()}
    if peak_snr_db is not None:
        from shared.scenario import replace_receiver

        loaded = {name: replace_receiver(sc, peak_snr_db=float(peak_snr_db)) for name, sc in loaded.items()}
    runs: list[Run] = []
    from beamlock.progress import progress_bar

    bar = progress_bar(len(loaded) * len(policies) * seeds, "bench", "run", enabled=progress)
    # Through the stack: one stack for the scenarios whose [site], [mount] and [receiver] it can serve
    # (agent_svc/stack.py refuses the others), started here for each group in turn; a stack named by
    # --connect serves them all.
    for group in _stack_groups(loaded) if stack and endpoint is None else [loaded]:
        session = sup = None
        try:
            if stack:
                session, sup = _stack(endpoint, group)
            for name in group:
                for pol in policies:
                    for seed in range(1, seeds + 1):
                        sc = loaded[name]
                        runs.append(run_on_stack(session, sc, pol, seed) if stack else run_inprocess(sc, pol, seed))
                        bar.update()
        finally:
            if session is not None:
                session.close()
            if sup is not None:
                sup.stop()
    bar.close()
    rows = aggregate(runs)
    pngs = []
    if plots:
        from beamlock.plots import write_all

        pngs = [str(p) for p in write_all(runs, rows, loaded, plots)]
    return {"plots": pngs, "mode": "stack" if stack else "inprocess", "seeds": seeds,
            "noise_profile": noise_profile or "as in each scenario",
            "peak_snr_db": peak_snr_db if peak_snr_db is not None else "as in each scenario",
            "timing": timing or "as in each scenario",
            "machine": f"{platform.node()} {platform.machine()} {platform.python_version()}",
            "floor": floors(loaded), "rows": rows,
            "runs": [{"scenario": r.scenario, "policy": r.policy, "seed": r.seed, **r.summary} for r in runs]}


def _scenario_path(name: str) -> Path:
    p = Path(name)
    if p.suffix == ".toml" and p.is_file():
        return p
    p = SCENARIOS / f"{name}.toml"
    if not p.is_file():
        raise ValueError(f"unknown scenario {name!r}; public: {', '.join(PUBLIC_SCENARIOS)}")
    return p


def _stack_groups(loaded: dict[str, Scenario]) -> list[dict[str, Scenario]]:
    """The scenarios in groups that one stack serves: equal [site], [mount] and [receiver], in order."""
    groups: list[dict[str, Scenario]] = []
    for name, sc in loaded.items():
        key = (sc.config.site, sc.config.mount, sc.config.receiver)
        for group in groups:
            first = next(iter(group.values())).config
            if (first.site, first.mount, first.receiver) == key:
                group[name] = sc
                break
        else:
            groups.append({name: sc})
    return groups


def _stack(endpoint: str | None, loaded: dict[str, Scenario]):
    """A running stack at endpoint, or one started here (for the first scenario's site)."""
    from beamlock import client
    from services.launcher import HEADLESS, TRACKING, Supervisor, free_port

    sup = None
    if endpoint is None:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        first = next(iter(loaded.values()))
        sup = Supervisor(endpoint=endpoint, site=first.config.site.name, config=first.source,
                         service_args={"sim": ["--scenario", first.source]}, services=HEADLESS)
        sup.start()
    session = client.connect(endpoint)
    site = next(iter(loaded.values())).config.site.name
    alive = client.live_services(session, site, wait_s=30.0, need=TRACKING)
    missing = [s for s in TRACKING if s not in alive]
    if missing:
        raise client.ClientError(f"services not alive: {', '.join(missing)}")
    return session, sup


def write_json(result: dict, path: str) -> None:
    Path(path).write_text(json.dumps(result, indent=2, default=lambda o: None))



def perf_stack(hours=(1, 2, 4, 8), rounds: int = 300) -> list[dict]:
    """The stack's speed figures, on a stack started here: mount command round trip over the bus
    beside a raw Zenoh query round trip through the same router (services/raw_echo.py), the
    four-hour session's wall time (target 60 s), and wall time against session length."""
    from beamlock import client
    from services.launcher import TRACKING, Supervisor, free_port

    m33 = load_scenario(_scenario_path("paper-m33"))
    walk = load_scenario(_scenario_path("random-walk"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sup = Supervisor(endpoint=endpoint, site=m33.config.site.name, config=m33.source,
                     service_args={"sim": ["--scenario", m33.source]}, services=TRACKING)
    sup.start()
    rows = []
    session = client.connect(endpoint)
    try:
        client.live_services(session, m33.config.site.name, wait_s=30.0, need=TRACKING)
        rows += round_trip_rows(*measure_round_trips(session, endpoint, m33.config.site.name, rounds,
                                                     log_dir=sup.log_dir))
        four = run_on_stack(session, m33, "fit", 1).summary
        rows.append({"what": "four-hour paper-m33 session on the stack (fit)", "wall_s": four["wall_s"],
                     "sim_s": four["sim_s"], "real_time_factor": four["sim_s"] / four["wall_s"],
                     "target_wall_s": 60.0, "ratio_to_target": four["wall_s"] / 60.0})
        for h in hours:
            raw = walk.to_dict()
            raw["scenario"]["end"] = _iso_plus(walk.t_start, h * 3600)
            raw["target"].pop("duration_s", None)
            from shared.scenario import from_dict

            sc = from_dict(raw)
            s = run_on_stack(session, sc, "fit", 1).summary
            rows.append({"what": f"random-walk session of {h} h on the stack (fit)", "hours": h, "wall_s": s["wall_s"],
                         "steps": s["steps"], "wall_s_per_hour": s["wall_s"] / h})
    finally:
        session.close()
        sup.stop()
    return rows


RAW_WHAT = "raw Zenoh query round trip (via the router)"
MOUNT_WHAT = "mount command round trip (heartbeat, via the router)"
MOUNT_TARGET_MS = 1.0
TARGET_RATIO_TO_RAW = 1.5  # issue 22: the mount's round trip at most 1.5x Zenoh's own
ROUND_TRIP_TIMEOUT_S = 2.0  # each get's limit: a missing reply is a failure, counted, not waited on
WARMUP_ROUNDS = 10  # of each, not counted: the first queries set up the router's routes


def measure_round_trips(session, endpoint: str, site: str, rounds: int, log_dir: Path | None = None,
                        timeout: float = ROUND_TRIP_TIMEOUT_S) -> tuple[dict, dict]:
    """`rounds` mount heartbeats (Bus.request) and as many raw gets to an echo (services/raw_echo.py,
    its own process on its own session, replying with as many bytes as the mount's heartbeat reply),
    both from `session` through the router at endpoint, alternating one of each (who goes first
    alternating too) so both see the same load.  Returns the samples of each as
    {"ms": [...], "failures": n, "rounds": n, ...}; a round that got no answer within timeout
    is a failure."""
    import os
    import subprocess

    from services import raw_echo
    from services.bus import Bus, BusError
    from services.transport import ZenohTransport
    from shared.protocol.keys import Keys
    from shared.protocol.messages import Command

    bus = Bus(session, Keys(site), "cli", "perf")
    key = bus.keys.cmd("mount", "heartbeat")
    request_bytes = len(bus.encode(Command(commander=bus.src)))
    # The mount's reply as it comes off the wire, to size the echo's (and to check the mount answers).
    first = next(iter(ZenohTransport(session).get(key, bus.encode(Command(commander=bus.src)), timeout)), None)
    if first is None or first.payload is None:
        raise RuntimeError(f"the mount did not answer {key} within {timeout:g} s"
                           + (f": {first.error}" if first is not None else ""))
    reply_bytes = len(first.payload)
    echo_key = raw_echo.echo_key(bus.keys)
    log_path = (log_dir or Path(".")) / "raw-echo.log"
    log = log_path.open("a")
    echo = subprocess.Popen([sys.executable, "-m", "services.raw_echo", "--connect", endpoint, "--site", site,
                             "--reply-bytes", str(reply_bytes)], stdout=log, stderr=subprocess.STDOUT,
                            stdin=subprocess.DEVNULL, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    log.close()
    raw = {"ms": [], "failures": 0, "rounds": rounds, "request_bytes": request_bytes, "reply_bytes": reply_bytes}
    mount = {"ms": [], "failures": 0, "rounds": rounds, "request_bytes": request_bytes, "reply_bytes": reply_bytes,
             "errors": []}
    payload = b"\x00" * request_bytes

    def raw_round(keep: bool) -> None:
        ms = raw_echo.round_trip_ms(session, echo_key, payload, timeout)
        if keep:
            if ms is None:
                raw["failures"] += 1
            else:
                raw["ms"].append(ms)

    def mount_round(keep: bool) -> None:
        t0 = time.perf_counter()
        try:
            bus.request(key, Command(commander=bus.src), timeout=timeout)
        except BusError as exc:
            if keep:
                mount["failures"] += 1
                if len(mount["errors"]) < 3:
                    mount["errors"].append(str(exc))
            return
        if keep:
            mount["ms"].append((time.perf_counter() - t0) * 1e3)

    try:
        if not raw_echo.wait_ready(session, echo_key, timeout_s=20.0):
            raise RuntimeError(f"the raw echo did not answer on {echo_key} within 20 s: see {log_path}")
        for i in range(WARMUP_ROUNDS + rounds):
            keep = i >= WARMUP_ROUNDS
            for fn in ((raw_round, mount_round) if i % 2 == 0 else (mount_round, raw_round)):
                fn(keep)
    finally:
        echo.terminate()
        try:
            echo.wait(5.0)
        except subprocess.TimeoutExpired:
            echo.kill()
            echo.wait()
        bus.close()
    return raw, mount


def round_trip_rows(raw: dict, mount: dict) -> list[dict]:
    """The raw Zenoh row and the mount's row from measure_round_trips' samples; the mount's carries
    its median over the raw median (ratio_to_raw, target TARGET_RATIO_TO_RAW)."""
    def stats(what: str, s: dict) -> dict:
        row = {"what": what, "rounds": s["rounds"], "failures": s["failures"],
               "request_bytes": s.get("request_bytes"), "reply_bytes": s.get("reply_bytes")}
        if not s["ms"]:
            return {**row, "error": f"no answer in {s['rounds']} rounds"
                    + (f" ({s['errors'][0]})" if s.get("errors") else "")}
        return {**row, "median_ms": float(np.median(s["ms"])), "p99_ms": float(np.percentile(s["ms"], 99))}

    raw_row, mount_row = stats(RAW_WHAT, raw), stats(MOUNT_WHAT, mount)
    if "median_ms" in mount_row:
        mount_row.update(target_ms=MOUNT_TARGET_MS, ratio_to_target=mount_row["median_ms"] / MOUNT_TARGET_MS,
                         target_ratio_to_raw=TARGET_RATIO_TO_RAW)
        if "median_ms" in raw_row:
            mount_row["ratio_to_raw"] = mount_row["median_ms"] / raw_row["median_ms"]
    return [raw_row, mount_row]


def _iso_plus(t: float, seconds: float) -> str:
    import datetime as dt

    return dt.datetime.fromtimestamp(t + seconds, dt.timezone.utc).isoformat()


def format_perf(rows: list[dict]) -> str:
    lines = []
    for r in rows:
        failed = f"   {r['failures']}/{r['rounds']} failed" if r.get("failures") else ""
        if "error" in r:
            lines.append(f"{r['what']:<58} {r['error']}")
        elif "decode_us" in r:
            lines.append(f"{r['what']:<58} {r['encode_us']:8.2f} / {r['decode_us']:.2f} us  ({r['bytes']} bytes)")
        elif "median_ms" in r and "target_ms" not in r:  # the raw Zenoh yardstick: no target of its own
            lines.append(f"{r['what']:<58} {r['median_ms']:8.3f} ms median   p99 {r['p99_ms']:.3f} ms{failed}")
        elif "median_ms" in r:
            lines.append(f"{r['what']:<58} {r['median_ms']:8.3f} ms median   target {r['target_ms']} ms   "
                         f"ratio {r['ratio_to_target']:.2f}" + (f"   p99 {r['p99_ms']:.3f} ms" if "p99_ms" in r else "")
                         + failed)
            if "ratio_to_raw" in r:
                lines.append(f"{'  over the raw Zenoh round trip':<58} {r['ratio_to_raw']:8.2f} x        "
                             f"target <= {r['target_ratio_to_raw']:g} x")
        elif "steps_per_s" in r:
            lines.append(f"{r['what']:<58} {r['steps_per_s']:8.0f} /s         target {r['target_steps_per_s']} /s  "
                         f"ratio {r['ratio_to_target']:.2f}")
        elif "real_time_factor" in r:
            lines.append(f"{r['what']:<58} {r['wall_s']:8.1f} s wall     target {r['target_wall_s']:g} s     "
                         f"ratio {r['ratio_to_target']:.2f}  ({r['real_time_factor']:.0f}x real time)")
        else:
            lines.append(f"{r['what']:<58} {r['wall_s']:8.1f} s wall     {r['steps']} steps, "
                         f"{r['wall_s_per_hour']:.1f} s per hour")
    return "\n".join(lines)
