"""`beamlock workers`, `beamlock jobs`, `beamlock train --remote`, `beamlock model list|use`: the
training workers and the model registry, from any machine that reaches the router."""

from __future__ import annotations

import json
import shlex
import sys
import time
from contextlib import contextmanager


@contextmanager
def _bus(args):
    from beamlock.cli import DEFAULT_ENDPOINT
    from beamlock.client import connect
    from services.bus import Bus
    from services.runtime import new_id
    from shared.keys import Keys

    session = connect(args.connect or DEFAULT_ENDPOINT)
    bus = Bus(session, Keys(args.site), "cli", f"cli-{new_id()[:6]}")
    try:
        yield bus
    finally:
        bus.close()
        session.close()


def _table(header: tuple[str, ...], rows: list[tuple]) -> None:
    rows = [tuple(str(v) for v in r) for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    for r in (header, *rows):
        print("  ".join(v.ljust(w) for v, w in zip(r, widths)).rstrip())


def cmd_workers(args) -> int:
    from services import training

    with _bus(args) as bus:
        found = training.workers(bus, wait_s=args.wait)
    if args.json:
        print(json.dumps([w.to_body() for w in found]))
        return 0 if found else 1
    if not found:
        print(f"no training workers on site {args.site} (start one: python -m trainer_svc.worker --connect ENDPOINT)")
        return 1
    _table(("worker", "host", "device", "cores", "state", "job", "steps"),
           [(w.worker, w.host, w.device, w.cores, "busy" if w.busy else "idle", w.job_id or "-",
             f"{w.timesteps}/{w.total}" if w.busy else "-") for w in found])
    return 0


def _job_row(j: dict) -> tuple:
    last = j["curve"][-1] if j["curve"] else {}
    mae = f"{last['mae_deg']:.4f}" if last.get("mae_deg") is not None else "-"
    eff = f"{last['efficiency']:.3f}" if last.get("efficiency") is not None else "-"
    return (j["job_id"], j["policy"], j["state"], j["worker"], j["attempt"], f"{j['timesteps']}/{j['total']}", mae,
            eff, j["name"], j["reason"])


def cmd_jobs(args) -> int:
    from services import training

    with _bus(args) as bus:
        if args.cancel:
            print(training.cancel(bus, args.cancel))
            return 0
        listing = training.jobs(bus)
    if args.json:
        print(json.dumps(listing))
        return 0
    if not listing:
        print("no jobs")
        return 0
    _table(("job", "policy", "state", "worker", "try", "steps", "MAE", "eff", "model", "note"),
           [_job_row(j) for j in listing])
    return 0


def cmd_train_remote(args) -> int:
    """Submit the job; follow it (unless --detach) to its end; exit 0 only when its model is registered."""
    from services import training
    from shared.messages import TrainJob

    command = "beamlock " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[0].endswith("beamlock") else ""
    job = TrainJob(policy=args.policy, timesteps=args.timesteps, seed=args.seed, eval_every=args.eval_every,
                   name=args.name or "", worker=args.worker or "", command=command[:1024]).validate()
    with _bus(args) as bus:
        job_id, worker = training.submit(bus, job)
        print(f"job {job_id}: {args.policy}, {args.timesteps} steps, on worker {worker}", flush=True)
        if args.detach:
            return 0
        t0 = time.monotonic()

        def show(entry: dict) -> None:
            last = entry["curve"][-1] if entry["curve"] else {}
            bits = [f"{time.monotonic() - t0:6.1f} s", entry["state"], f"on {entry['worker']}",
                    f"{entry['timesteps']}/{entry['total']} steps"]
            if last.get("mae_deg") is not None:
                bits.append(f"MAE {last['mae_deg']:.4f} deg, efficiency {last['efficiency']:.3f}, "
                            f"{last['steps_per_s']:.0f} steps/s")
            if entry["reason"]:
                bits.append(entry["reason"])
            if not args.quiet or entry["state"] != "running":
                print("job " + job_id + ": " + "; ".join(bits), flush=True)

        try:
            end = training.follow_job(bus, job_id, show)
        except KeyboardInterrupt:
            print(f"\njob {job_id} goes on on its worker; `beamlock jobs --cancel {job_id}` ends it", file=sys.stderr)
            return 130
    if end["state"] != "done":
        print(f"job {job_id} {end['state']}: {end['reason']}", file=sys.stderr)
        return 1
    print(f"job {job_id} done: model {end['model']} registered (use it: beamlock model use {end['model']})")
    return 0


def cmd_model(args) -> int:
    from services import training

    with _bus(args) as bus:
        if args.action == "use":
            if not args.name:
                raise ValueError("model use needs a NAME (beamlock model list shows them)")
            print(training.use_model(bus, args.name))
            return 0
        listing = training.models(bus)
    if args.json:
        print(json.dumps(listing))
        return 0
    _table(("model", "policy", "timesteps", "MAE", "eff", "bytes"),
           [(m["name"], m["policy"], m.get("timesteps") or "-",
             f"{m['eval']['mae_deg']:.4f}" if m.get("eval", {}).get("mae_deg") is not None else "-",
             f"{m['eval']['efficiency']:.3f}" if m.get("eval", {}).get("efficiency") is not None else "-",
             m["bytes"]) for m in listing])
    return 0


def add_parsers(sub, common) -> None:
    wk = sub.add_parser("workers", help="the training workers: device, cores, idle or busy, the job they run")
    common(wk)
    wk.add_argument("--wait", type=float, default=2.0, help="seconds to collect the workers' answers")
    wk.add_argument("--json", action="store_true")
    wk.set_defaults(fn=cmd_workers)

    jb = sub.add_parser("jobs", help="the training jobs on the trainer's job board, and their state")
    common(jb)
    jb.add_argument("--cancel", default=None, metavar="JOB", help="cancel this job")
    jb.add_argument("--json", action="store_true")
    jb.set_defaults(fn=cmd_jobs)

    md = sub.add_parser("model", help="the model registry: list its models, or put one on the running session")
    common(md)
    md.add_argument("action", choices=("list", "use"))
    md.add_argument("name", nargs="?", default=None, help="for use: the registry model")
    md.add_argument("--json", action="store_true")
    md.set_defaults(fn=cmd_model)
