"""The `beamlock` command: up, track, viewer, status, echo, train, tune, bench, perf, certs, pointing,
passes, workers, jobs, model."""

from __future__ import annotations

import argparse
import dataclasses
import faulthandler
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from services.flags import FlagParser, endpoint, integer, port, real
from services.launcher import HEADLESS, STACK, TRACKING, Supervisor, free_port, parse_endpoint, port_open
from services.zenoh_conf import DEFAULT_ENDPOINT as ZENOH_DEFAULT_ENDPOINT
from shared.config import DEFAULT_SITE, NOISE_PROFILES, TIMING_MODELS, ConfigError
from shared.paths import DEFAULT_SCENARIO, logs_dir
from shared.protocol.policies import NAMES as POLICIES, TRAINABLE
from viewer_svc.options import DEFAULT_HOST, DEFAULT_PORT, add_page_args, page_argv

DEFAULT_ENDPOINT = os.environ.get("BEAMLOCK_CONNECT", ZENOH_DEFAULT_ENDPOINT)


def _client():
    from beamlock import client  # zenoh is imported only by verbs that talk to the bus

    return client


def _start_stack(args, endpoint: str, scenario_path: str, site: str,
                 services: tuple[str, ...] = STACK) -> Supervisor:
    """Router and services as children, supervised in the background.  Every service reads the
    configuration file, or else the scenario file itself (its [site], [mount], [receiver] and
    [sim] sections), so the run is what the scenario says."""
    service_args = {"sim": ["--scenario", scenario_path],
                    "viewer": ["--scenario", scenario_path, "--host", getattr(args, "viewer_host", DEFAULT_HOST),
                               "--http-port", str(getattr(args, "viewer_port", DEFAULT_PORT))]}
    if getattr(args, "speed", None) is not None:
        service_args["sim"].extend(["--speed", str(args.speed)])
    sup = Supervisor(endpoint=endpoint, site=site, config=getattr(args, "config", None) or scenario_path,
                     service_args=service_args, log_dir=Path(args.log_dir), services=services,
                     workers=getattr(args, "workers", 0) or 0, secure=getattr(args, "secure", False))
    sup.start()
    if sup.secure:  # this process (its session, and each command it sends) logs in as the operator
        os.environ.update(BEAMLOCK_USER="operator", BEAMLOCK_PASSWORD_FILE=str(sup.secrets / "operator.password"))
        os.environ.pop("BEAMLOCK_PASSWORD", None)
    sup.watch(lambda event: print(f"beamlock: {event}", file=sys.stderr))
    return sup


def _wait_stack(session, site: str, timeout_s: float, need: tuple[str, ...] = TRACKING) -> None:
    client = _client()
    alive = client.live_services(session, site, wait_s=timeout_s, need=need)
    missing = [s for s in need if s not in alive]
    if missing:
        raise client.ClientError(f"services not alive after {timeout_s:g} s: {', '.join(missing)}")


def _print_warnings(scenario) -> None:
    """The scenario's warnings (stale TLE elements), one line each, once."""
    for w in scenario.warnings:
        print(f"beamlock: warning: {w}", file=sys.stderr)


def cmd_up(args) -> int:
    if args.workers < 0:
        raise ValueError(f"--workers must be 0 or more, got {args.workers}")
    client = _client()
    endpoint = f"tcp/127.0.0.1:{args.port}"
    from shared.scenario import load_scenario

    from shared.config import load_config

    scenario = load_scenario(args.scenario, args.seed)
    _print_warnings(scenario)
    config = load_config(args.config) if args.config else scenario.config
    site = config.site.name
    services = tuple(s for s in (HEADLESS if args.no_viewer else STACK) if s != "sim" or config.needs_simulator)
    sup = _start_stack(args, endpoint, args.scenario, site, services)
    print(f"beamlock: router on {endpoint}; site {site}; services: {', '.join(services)}"
          + (f", {args.workers} training worker(s)" if args.workers else "") + f"; logs in {sup.folder}/",
          file=sys.stderr)
    if sup.secrets is not None:
        print(f"beamlock: secured router: every service logs in as itself; logins in {sup.secrets}/ (another shell: "
              f"BEAMLOCK_USER=operator BEAMLOCK_PASSWORD_FILE={sup.secrets}/operator.password beamlock status "
              f"--connect {endpoint} --site {site}); "
              "the page is read only (its login is the viewer's)", file=sys.stderr)
    session = None
    try:
        session = client.connect(endpoint)
        _wait_stack(session, site, 30.0, tuple(s for s in TRACKING if s in services))
        print("beamlock: all services alive (beamlock status / beamlock echo 'beamlock/**' in another shell)",
              file=sys.stderr)
        if "viewer" in services:
            print(f"beamlock: viewer on {client.viewer_url(session, site, 30.0)}", file=sys.stderr)
        if not args.no_track:
            print(f"beamlock: tracking {scenario.name} with {args.policy} (seed {scenario.seed})", file=sys.stderr)
            summary = client.run_track(session, scenario, args.policy, scenario.seed)
            print(_summary_text(summary), file=sys.stderr)
        if args.once:
            return 0 if args.no_track or summary.get("phase") == "DONE" else 1
        print("beamlock: stack is up; Ctrl-C stops everything", file=sys.stderr)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:  # SIGINT or SIGTERM (main() sets both)
        print("\nbeamlock: stopping", file=sys.stderr)
        return 0
    finally:
        _ignore_stop_signals("still stopping the stack")
        if session is not None:
            session.close()
        sup.stop()


def _summary_text(s: dict) -> str:
    def f(v, fmt):
        return format(v, fmt) if isinstance(v, (int, float)) else "-"

    return (f"{s.get('scenario')} / {s.get('policy')} / seed {s.get('seed')}: {s.get('phase')}  "
            f"MAE {f(s.get('mae_deg'), '.4f')} deg  max {f(s.get('max_deg'), '.4f')}  "
            f"efficiency {f(s.get('efficiency'), '.3f')} (loss {f(s.get('loss_db'), '.2f')} dB)  "
            f"RMS {f(s.get('rms_deg'), '.4f')}  SD {f(s.get('sd_deg'), '.4f')}  "
            f"SNR {f(s.get('mean_snr_db'), '.2f')} dB  steps {s.get('steps')}  "
            f"sim {f(s.get('sim_s'), '.0f')} s in {f(s.get('wall_s'), '.1f')} s wall"
            + (f"  ({s['message']})" if s.get("message") else "") + (f"\nrecord: {s['record']}" if s.get("record") else "")
            + (f"\n{s['pointing_model']}" if s.get("pointing_model") else ""))


def cmd_track(args) -> int:
    client = _client()
    from shared.scenario import load_scenario

    scenario = load_scenario(args.scenario, args.seed)
    _print_warnings(scenario)
    if args.record_iq:  # the scenario's [agent] record_iq, overridden: the agent.start carries it
        agent = dataclasses.replace(scenario.agent, record_iq=os.path.abspath(args.record_iq))
        scenario = dataclasses.replace(scenario, agent=agent)
    endpoint = args.connect or DEFAULT_ENDPOINT
    host, port = parse_endpoint(endpoint)
    sup = None
    services = tuple(s for s in HEADLESS if s != "sim" or scenario.config.needs_simulator)
    running = port_open(host, port)
    if running and args.speed is not None:
        raise client.ClientError(f"--speed paces the simulator of a stack that track starts itself; the stack at "
                                 f"{endpoint} runs at its own pace (start it with `beamlock up --speed N`)")
    if not running:
        if args.connect:
            raise client.ClientError(f"no router at {endpoint}")
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        print(f"beamlock: no stack running; starting one on {endpoint}", file=sys.stderr)
        sup = _start_stack(args, endpoint, args.scenario, scenario.config.site.name, services)
    session = client.connect(endpoint)
    try:
        _wait_stack(session, scenario.config.site.name, 30.0, tuple(s for s in TRACKING if s in services))
        summary = client.run_track(session, scenario, args.policy, scenario.seed, show_status=not args.quiet,
                                   model=args.model)
    finally:
        if sup:
            _ignore_stop_signals("still stopping the stack")
        session.close()
        if sup:
            sup.stop()
    if args.json:
        print(json.dumps(summary))
    else:
        print(_summary_text(summary))
    return 0 if summary.get("phase") == "DONE" else 1


def cmd_pointing(args) -> int:
    from beamlock.pointing import main as pointing_main

    print(pointing_main(args.file, args.plot, args.json))
    return 0


def cmd_viewer(args) -> int:
    """The viewer in this process, on a stack running here or elsewhere."""
    from viewer_svc.__main__ import main as viewer_main

    endpoint = args.connect or DEFAULT_ENDPOINT
    host, port = parse_endpoint(endpoint)
    if not port_open(host, port):
        raise RuntimeError(f"no router at {endpoint}; start a stack with `beamlock up` or give --connect")
    argv = ["--connect", endpoint, "--site", args.site, *page_argv(args)]
    print(f"beamlock: viewer of {endpoint} (site {args.site}); its address follows (`viewer on ...`)",
          file=sys.stderr)
    return viewer_main(argv)


def cmd_rotctld(args) -> int:
    """The mount behind Hamlib's rotctld protocol (beamlock/rotctld.py), until Ctrl-C."""
    import logging

    from beamlock.rotctld import BusMountLink, RotctlProtocol, serve
    from services.bus import Bus
    from services.runtime import new_id
    from shared.protocol.keys import Keys

    logging.basicConfig(level=logging.INFO, format="%(asctime)s rotctld %(levelname)s %(message)s")
    endpoint = args.connect or DEFAULT_ENDPOINT
    host, port = parse_endpoint(endpoint)
    if not port_open(host, port):
        raise RuntimeError(f"no router at {endpoint}; start a stack with `beamlock up` or give --connect")
    session = _client().connect(endpoint)
    try:
        bus = Bus(session, Keys(args.site), "rotctld", f"cli-{new_id()[:6]}")
        link = BusMountLink(bus)
        try:
            server = serve(args.host, args.port, lambda: RotctlProtocol(link, args.allow_commands,
                                                                        f"beamlock mount at {args.site}"))
        except OSError as exc:
            raise RuntimeError(f"cannot listen on {args.host}:{args.port}: {exc.strerror or exc}") from None
        mode = "commands allowed" if args.allow_commands else "read-only (--allow-commands to command it)"
        print(f"beamlock rotctld: Hamlib rotctld protocol on {args.host}:{server.server_address[1]} for the mount "
              f"of site {args.site} via {endpoint}, {mode}; e.g. `rotctl -m 2 -r {args.host}:"
              f"{server.server_address[1]} p`", file=sys.stderr, flush=True)
        thread = threading.Thread(target=server.serve_forever, name="rotctld-server", daemon=True)
        thread.start()
        try:
            while thread.is_alive():
                thread.join(0.5)
        except KeyboardInterrupt:
            pass
        server.shutdown()
        server.server_close()
        link.close()
    finally:
        session.close()
    return 0


def cmd_status(args) -> int:
    client = _client()
    session = client.connect(args.connect or DEFAULT_ENDPOINT)
    try:
        alive = client.live_services(session, args.site, wait_s=args.wait,
                                     need=(args.service,) if args.service else ())
        states = {(s.service, s.instance): s for s in client.service_states(session, args.site)}
    finally:
        session.close()
    if not alive:
        print(f"no beamlock services alive on site {args.site}")
        return 1
    if args.service and args.service not in alive:
        print(f"{args.service} is not alive on site {args.site} (alive: {', '.join(sorted(alive))})")
        return 1
    rows = []
    for svc in sorted(alive):
        for a in alive[svc]:
            st = states.get((svc, a.instance))
            since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(st.started_t)) if st else "?"
            up = f"{time.time() - st.started_t:.0f} s" if st else "?"
            detail = ""
            if st:
                s = st.state
                detail = s.get("state") or s.get("phase") or s.get("scenario") or ""
            rows.append((svc, a.instance, st.host if st else "?", str(st.pid) if st else "?", since, up, str(detail)))
    if args.json:
        print(json.dumps([dict(zip(("service", "instance", "host", "pid", "since", "uptime", "state"), r)) for r in rows]))
        return 0
    print_table(("service", "instance", "host", "pid", "since", "up", "state"), rows)
    return 0


def print_table(header: tuple[str, ...], rows: list[tuple]) -> None:
    """Columns as wide as their widest cell, two spaces apart (status, workers, jobs, model list)."""
    rows = [tuple(str(v) for v in r) for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    for r in (header, *rows):
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)))


def cmd_echo(args) -> int:
    client = _client()
    session = client.connect(args.connect or DEFAULT_ENDPOINT)
    try:
        client.echo(session, args.keyexpr, args.count)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        # The reader left: point stdout at /dev/null so the interpreter's own flush at exit is quiet.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    return 0


class _ProgressPublisher:
    """Training and tuning progress on the bus (trainer/tm/progress), when --connect is given."""

    def __init__(self, args, policy: str):
        self.policy = policy
        self.session = self.bus = None
        if getattr(args, "connect", None):
            from services.bus import Bus
            from services.runtime import new_id
            from shared.protocol.keys import Keys

            self.session = _client().connect(args.connect)
            self.bus = Bus(self.session, Keys(args.site), "trainer", f"cli-{new_id()[:6]}")

    def __call__(self, run: str, steps: int, total: int, result: dict | None, done: bool = False) -> None:
        if self.bus is None:
            return
        from shared.protocol.messages import TrainingProgress

        r = result or {}
        self.bus.publish(self.bus.keys.tm("trainer", "progress"),
                         TrainingProgress(run=run, policy=self.policy, timesteps=steps, total=total,
                                          mae_deg=r.get("mae_deg"), max_deg=r.get("max_deg"),
                                          mean_reward=r.get("mean_reward"), done=done,
                                          median_mae_deg=r.get("median_mae_deg"), lost=r.get("lost"),
                                          episodes=r.get("episodes")))

    def close(self) -> None:
        if self.session is not None:
            self.bus.close()
            self.session.close()


def cmd_train(args) -> int:
    if args.remote:
        from beamlock.training_cli import cmd_train_remote

        return cmd_train_remote(args)
    for flag, value in (("--worker", args.worker), ("--name", args.name), ("--detach", args.detach)):
        if value:
            raise ValueError(f"{flag} is for a job on a worker: add --remote")
    from trainer_svc.train import train

    pub = _ProgressPublisher(args, args.policy)
    try:
        card = train(policy=args.policy, timesteps=args.timesteps, seed=args.seed, device=args.device,
                     eval_every=args.eval_every, out=args.out, progress=not args.quiet,
                     overrides={"env": dict(args.env)} if args.env else None,
                     on_eval=lambda steps, result: pub(f"train-{args.policy}-s{args.seed}", steps, args.timesteps,
                                                       result))
        pub(f"train-{args.policy}-s{args.seed}", args.timesteps, args.timesteps, card["eval"], done=True)
    finally:
        pub.close()
    from services.training import held_out

    e = card["eval"]
    print(f"trained {card['policy']}: {card['timesteps']} steps in {card['wall_s']:.0f} s; held-out evaluation: "
          f"{held_out(e)}, mean MAE {e['mae_deg']:.4f} deg, max {e['max_deg']:.3f} deg, mean reward "
          f"{e['mean_reward']:.1f}")
    return 0


def _env_setting(text: str) -> tuple[str, object]:
    """--env KEY=VALUE: the value read as YAML (a number, a list, true/false, a word)."""
    import yaml

    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE")
    try:
        return key.strip(), yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not readable: {exc}") from None


def _peak_snr_db(text: str) -> float:
    """--peak-snr-db: a number in [receiver] peak_snr_db's range."""
    import math

    from shared.config import ReceiverConfig
    from shared.fields import limits

    meta = limits(ReceiverConfig, "peak_snr_db")
    lo, hi = meta["ge"], meta["le"]
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and lo <= value <= hi):
        raise argparse.ArgumentTypeError(f"{text} is outside [{lo:g}, {hi:g}] dB")
    return value


def cmd_bench(args) -> int:
    from beamlock import bench

    if args.farm:
        from beamlock import farm_bench

        result = farm_bench.run(jobs=args.farm_jobs, progress=lambda line: print(line, file=sys.stderr))
        print(farm_bench.format_result(result))
        if args.json:
            bench.write_json({"farm": result}, args.json)
        return 0
    if args.perf:
        from beamlock.perf import all_env_throughput

        rows = all_env_throughput() + bench.perf_stack()
        print(bench.format_perf(rows))
        if args.json:
            bench.write_json({"perf": rows}, args.json)
        return 0
    scenarios = tuple(args.scenarios.split(",")) if args.scenarios else bench.PUBLIC_SCENARIOS
    policies = tuple(args.policies.split(",")) if args.policies else bench.POLICIES
    unknown = [p for p in policies if p not in POLICIES]
    if unknown:  # refused before any session runs
        print(f"beamlock bench: unknown polic{'y' if len(unknown) == 1 else 'ies'} {', '.join(unknown)}; "
              f"known: {', '.join(POLICIES)}", file=sys.stderr)
        return 2
    result = bench.bench(scenarios, policies, args.seeds, stack=args.stack, progress=not args.quiet,
                         endpoint=args.connect, plots=args.plots, noise_profile=args.noise_profile,
                         peak_snr_db=args.peak_snr_db, timing=args.timing)
    print(bench.format_table(result["rows"], result["floor"]))
    if args.json:
        bench.write_json(result, args.json)
        print(f"figures written to {args.json}", file=sys.stderr)
    return 0 if all(r["phases"] == ["DONE"] for r in result["rows"]) else 1


def cmd_perf(args) -> int:
    from beamlock.perf import main as perf_main

    rows = perf_main(quiet=args.json)
    if args.json:
        print(json.dumps(rows))
    return 0


def cmd_tune(args) -> int:
    if args.remote:
        from beamlock.training_cli import cmd_tune_remote

        return cmd_tune_remote(args)
    for flag, value in (("--workers", args.workers), ("--proxy-host", args.proxy_host != "127.0.0.1"),
                        ("--best-timesteps", args.best_timesteps != 200_000)):
        if value:
            raise ValueError(f"{flag} is for a study on the workers: add --remote")
    from trainer_svc import tune

    storage = args.storage or tune.default_storage(args.study)
    if args.train_best:
        card = tune.train_best(args.policy, storage, args.study, args.timesteps, args.train_best)
        from services.training import held_out
        from shared.paths import models_dir

        print(f"trained the best trial of {args.study} as {models_dir() / args.train_best}: held-out "
              f"{held_out(card['eval'])}")
        return 0
    pub = _ProgressPublisher(args, args.policy)
    try:
        out = tune.tune(args.policy, args.trials, storage, args.study, args.timesteps, prune_above=args.prune_above,
                        seed=args.seed, progress=pub)
    finally:
        pub.close()
    print(json.dumps(out) if args.json else
          f"study {out['study']} ({storage}): {out['trials']} trials, {out['complete']} complete, {out['pruned']} "
          f"pruned; best (mean held-out) MAE {out['best_mae_deg']} deg with {out['best_params']}")
    return 0


SEED = integer(0, 2**32 - 1)  # numpy's seeds
SPEED = real(0.0, 10_000.0)  # x real time; 0: as fast as it goes
WAIT_S = real(0.0, 3600.0, open_lo=True)


def build_parser() -> argparse.ArgumentParser:
    p = FlagParser(prog="beamlock", description="beamlock: closed-loop radio telescope tracking")
    sub = p.add_subparsers(dest="verb", required=True)

    def common(sp, connect=True):
        sp.add_argument("--site", default=os.environ.get("BEAMLOCK_SITE", DEFAULT_SITE))
        if connect:
            sp.add_argument("--connect", "-e", default=None, metavar="ENDPOINT", type=endpoint(),
                            help=f"router endpoint (default {DEFAULT_ENDPOINT})")

    up = sub.add_parser("up", help="start the whole stack in simulation and track the default scenario")
    up.add_argument("--port", type=port(allow_zero=False), default=parse_endpoint(DEFAULT_ENDPOINT)[1])
    up.add_argument("--config", default=None,
                    help="configuration TOML for every service (default: the scenario file's sections)")
    up.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    up.add_argument("--policy", default="fit", choices=POLICIES)
    up.add_argument("--seed", type=SEED, default=None)
    up.add_argument("--speed", type=SPEED, default=None, help="pace the sim clock at N x real time (0: as fast as it goes)")
    up.add_argument("--no-track", action="store_true", help="start the services only")
    up.add_argument("--once", action="store_true", help="exit after the session instead of staying up")
    up.add_argument("--log-dir", default=str(logs_dir()), help="service logs (default $BEAMLOCK_LOGS or .beamlock/logs)")
    up.add_argument("--no-viewer", action="store_true", help="do not start the 3D page")
    up.add_argument("--secure", action="store_true",
                    help="a router with logins and access control (deploy/router-secure.json5): fresh passwords "
                         "in LOG_DIR/stack-PORT/secrets, each service logged in as itself, this CLI as the operator")
    up.add_argument("--workers", type=integer(0, 64), default=0, metavar="N",
                    help="also start N training workers here (beamlock train --remote, tune --remote)")
    up.add_argument("--viewer-host", default=DEFAULT_HOST, help="address of the 3D page (0.0.0.0 to expose it)")
    up.add_argument("--viewer-port", type=port(), default=DEFAULT_PORT, help="port of the 3D page (0: a free one)")
    up.set_defaults(fn=cmd_up)

    vw = sub.add_parser("viewer", help="the 3D page (viser) of a running stack, here or elsewhere")
    common(vw)
    add_page_args(vw, port_flag="--port")
    vw.set_defaults(fn=cmd_viewer)

    tr = sub.add_parser("track", help="run a scenario through the distributed stack (starting one if needed)")
    tr.add_argument("--connect", "-e", default=None, metavar="ENDPOINT", type=endpoint(),
                    help=f"router endpoint (default {DEFAULT_ENDPOINT})")
    tr.add_argument("--scenario", required=True)
    tr.add_argument("--policy", required=True, choices=POLICIES)
    tr.add_argument("--seed", type=SEED, default=None)
    tr.add_argument("--json", action="store_true", help="print one JSON object with the figures on stdout")
    tr.add_argument("--model", default="", help="learned policies: a model file/dir or registry:NAME "
                                                "(default: the shipped models/<policy>)")
    tr.add_argument("--quiet", "-q", action="store_true", help="no live status line")
    tr.add_argument("--speed", type=SPEED, default=None, help="pace the sim clock at N x real time (0: as fast as it goes)")
    tr.add_argument("--record-iq", default="", metavar="DIR",
                    help="record every dwell's IQ as SigMF in DIR/<session>.sigmf-{data,meta}, on the SDR "
                         "service's host (default: the scenario's [agent] record_iq)")
    tr.add_argument("--log-dir", default=str(logs_dir()), help="logs of a stack track starts")
    tr.set_defaults(fn=cmd_track, config=None)

    tn = sub.add_parser("train", help="train a learned policy with PPO (progress bar, evaluation, checkpoints)")
    tn.add_argument("--policy", choices=TRAINABLE, default="rl")
    tn.add_argument("--timesteps", type=integer(1), default=200_000)
    tn.add_argument("--seed", type=SEED, default=0)
    tn.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    tn.add_argument("--eval-every", type=integer(1), default=20_000, help="steps between held-out evaluations")
    tn.add_argument("--out", default=None, help="where to save the model (default: runs/<run>/model; runs/ is $BEAMLOCK_RUNS if set)")
    tn.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    tn.add_argument("--env", action="append", type=_env_setting, default=[], metavar="KEY=VALUE",
                    help="an environment setting over hyperparams.yaml's (trainer_svc/env.py EnvConfig), e.g. "
                         "servo_fraction=0.3; repeatable")
    tn.add_argument("--connect", "-e", default=None, metavar="ENDPOINT", type=endpoint(),
                    help="publish progress on this router; with --remote, the router of the workers "
                         f"(default {DEFAULT_ENDPOINT})")
    tn.add_argument("--site", default=os.environ.get("BEAMLOCK_SITE", DEFAULT_SITE))
    tn.add_argument("--remote", action="store_true",
                    help="train on an idle worker (python -m trainer_svc.worker) and register the model there")
    tn.add_argument("--worker", default=None, metavar="NAME", help="with --remote: this worker (beamlock workers)")
    tn.add_argument("--name", default=None, help="with --remote: the model's registry name (default <policy>-<job>)")
    tn.add_argument("--detach", action="store_true", help="with --remote: submit and exit (beamlock jobs follows it)")
    tn.set_defaults(fn=cmd_train)

    tu = sub.add_parser("tune", help="Optuna study over PPO and env parameters; run it again elsewhere to add workers")
    tu.add_argument("--policy", choices=TRAINABLE, default="rl")
    tu.add_argument("--study", default="beamlock")
    tu.add_argument("--storage", default=None,
                    help="journal:PATH (default runs/tune/<study>.journal; runs/ is $BEAMLOCK_RUNS if set), an RDB URL, or grpc://HOST:PORT")
    tu.add_argument("--trials", type=integer(1, 100_000), default=20, help="trials this worker runs")
    tu.add_argument("--timesteps", type=integer(1), default=50_000, help="training steps per trial")
    tu.add_argument("--prune-above", type=real(0.0, open_lo=True), default=None, metavar="DEG",
                    help="also prune trials whose evaluation MAE exceeds this")
    tu.add_argument("--seed", type=SEED, default=None, help="the sampler's seed")
    tu.add_argument("--train-best", default=None, metavar="NAME",
                    help="train the best trial's config for --timesteps and register it as models/NAME")
    tu.add_argument("--json", action="store_true")
    tu.add_argument("--connect", "-e", default=None, metavar="ENDPOINT", type=endpoint(),
                    help="publish progress on this router; with --remote, the workers' router")
    tu.add_argument("--site", default=os.environ.get("BEAMLOCK_SITE", DEFAULT_SITE))
    tu.add_argument("--remote", action="store_true",
                    help="run the study on idle workers through Optuna's gRPC storage proxy (started here "
                         "unless --storage grpc://... names one); --trials is then the study's complete trials")
    tu.add_argument("--workers", type=integer(1, 1024), default=None, metavar="N", help="with --remote: this many workers (default all idle)")
    tu.add_argument("--proxy-host", default="127.0.0.1",
                    help="with --remote: the address the study server listens on, and the workers reach it at")
    tu.add_argument("--proxy-port", type=port(), default=0, help="with --remote: its port (default a free one)")
    tu.add_argument("--best-timesteps", type=integer(1), default=200_000,
                    help="with --remote --train-best: training steps for the best trial's model")
    tu.add_argument("--quiet", "-q", action="store_true", help="with --remote: print only the jobs' changes of state")
    tu.set_defaults(fn=cmd_tune)

    bn = sub.add_parser("bench", help="every policy on every public scenario, same seeds, beside the paper")
    bn.add_argument("--scenarios", default=None, help="comma-separated names or files (default: the public set)")
    bn.add_argument("--policies", default=None, help=f"comma-separated (default: {','.join(POLICIES)})")
    bn.add_argument("--seeds", type=integer(1, 1000), default=1, help="seeds 1..N for every row")
    mode = bn.add_mutually_exclusive_group()
    mode.add_argument("--inprocess", action="store_true", help="run each session in this process (default)")
    mode.add_argument("--stack", action="store_true", help="run each session through the distributed stack")
    bn.add_argument("--connect", "-e", default=None, metavar="ENDPOINT", type=endpoint(), help="with --stack: a running stack")
    bn.add_argument("--json", default=None, metavar="FILE", help="write every figure as JSON")
    bn.add_argument("--plots", default=None, metavar="DIR", help="write the PNG plots here")
    bn.add_argument("--noise-profile", default=None, choices=NOISE_PROFILES,
                    help="run every scenario in this noise profile (default: each scenario's own)")
    bn.add_argument("--peak-snr-db", type=_peak_snr_db, default=None, metavar="DB",
                    help="run every scenario at this on-axis peak SNR (default: each scenario's [receiver] peak_snr_db)")
    bn.add_argument("--timing", default=None, choices=TIMING_MODELS,
                    help="run every scenario in this timing model: servo, each move at the axes' rates "
                         "(default: each scenario's [sim] timing)")
    bn.add_argument("--perf", action="store_true",
                    help="the speed figures instead: decision latency, env steps/s, mount round trip, stack wall time")
    bn.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    bn.add_argument("--farm", action="store_true",
                    help="the training farm's figures: jobs per minute, job end to a usable model, the time to notice "
                         "a lost worker (starts its own router, trainer and two workers)")
    bn.add_argument("--farm-jobs", type=integer(1, 1000), default=8, help="with --farm: the jobs timed for jobs per minute")
    bn.set_defaults(fn=cmd_bench)

    pf = sub.add_parser("perf", help="policy decision latency and training-env throughput, against their targets")
    pf.add_argument("--json", action="store_true")
    pf.set_defaults(fn=cmd_perf)

    ce = sub.add_parser("certs", help="a test CA and leaf certificates for a TLS router and its clients "
                                      "(docs/SECURITY.md); `beamlock certs --help` for the flags", add_help=False)
    ce.add_argument("rest", nargs=argparse.REMAINDER)  # main() hands `certs ...` to beamlock.certs whole

    rc = sub.add_parser("rotctld", help="serve the mount to Gpredict, SatNOGS or rotctl over Hamlib's rotctld "
                                        "protocol (`rotctl -m 2 -r HOST:4533 p`)")
    common(rc)
    rc.add_argument("--host", default="127.0.0.1", help="address to listen on (0.0.0.0 to expose it)")
    rc.add_argument("--port", type=port(), default=4533, help="TCP port (Hamlib's default 4533; 0: a free one)")
    rc.add_argument("--allow-commands", action="store_true",
                    help="let clients command the mount (P, S, K), through its safety checks; default read-only")
    rc.set_defaults(fn=cmd_rotctld)

    st = sub.add_parser("status", help="which services are alive, where, since when")
    common(st)
    st.add_argument("--wait", type=WAIT_S, default=1.0, help="seconds to collect liveliness tokens")
    st.add_argument("--json", action="store_true")
    st.add_argument("--service", default=None, help="exit 1 unless this service is alive (a health check)")
    st.set_defaults(fn=cmd_status)

    pm = sub.add_parser("pointing", help="a pointing model learned while tracking ([agent] pointing_model): its terms")
    pm.add_argument("file", help="its JSON file; a bare name is looked for in the sessions folder too")
    pm.add_argument("--plot", default=None, metavar="PNG", help="also draw its samples and residuals")
    pm.add_argument("--json", action="store_true", help="the file's fit and sessions as JSON (not its samples)")
    pm.set_defaults(fn=cmd_pointing)

    from beamlock.passes import add_parser as add_passes_parser
    from beamlock.training_cli import add_parsers as add_training_parsers

    add_passes_parser(sub)

    add_training_parsers(sub, common)

    ec = sub.add_parser("echo", help="print live messages on a key expression as JSON lines")
    common(ec)
    ec.add_argument("keyexpr", help="e.g. 'beamlock/**' or 'beamlock/kmitl/mount/tm/state'")
    ec.add_argument("--count", "-n", type=integer(0), default=0, help="exit after N messages")
    ec.set_defaults(fn=cmd_echo)
    return p


# Each ends a verb as Ctrl-C does: SIGHUP too (the terminal `up` ran in closed), which before killed it
# with status 129 and no "stopping" line, leaving the stack's stop to PR_SET_PDEATHSIG.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _stop_on_signals() -> None:
    """SIGINT, SIGTERM and SIGHUP all end a verb as Ctrl-C does (KeyboardInterrupt), whatever the shell
    set before: a `beamlock up &` in a script inherits SIGINT ignored, and SIGTERM would kill it
    before it stopped its stack."""
    def stop(signum, _frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    for sig in STOP_SIGNALS:
        signal.signal(sig, stop)
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # `kill -USR1`: every thread's stack on stderr


def _ignore_stop_signals(why: str) -> None:
    """While a stack is being stopped, another signal must not cut the stop short."""
    def note(signum, _frame):
        print(f"beamlock: {why} ({signal.Signals(signum).name} ignored)", file=sys.stderr)

    for sig in STOP_SIGNALS:
        signal.signal(sig, note)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["certs"]:  # its own flags, parsed by beamlock.certs
        from beamlock.certs import main as certs_main

        return certs_main(argv[1:], prog="beamlock certs")
    args = build_parser().parse_args(argv)
    _stop_on_signals()
    from beamlock.client import ClientError

    try:
        return args.fn(args)
    except (ClientError, ConfigError, RuntimeError, ValueError) as exc:
        print(f"beamlock {args.verb}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
