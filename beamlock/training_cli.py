"""`beamlock workers`, `beamlock jobs`, `beamlock train --remote`, `beamlock model list|use`: the
training workers and the model registry, from any machine that reaches the router."""

from __future__ import annotations

import json
import shlex
import sys
import time
from contextlib import contextmanager

import msgspec

from shared.protocol.messages import JobSummary
from services.flags import real


@contextmanager
def _bus(args):
    from beamlock.cli import DEFAULT_ENDPOINT
    from beamlock.client import connect
    from services.bus import Bus
    from services.runtime import new_id
    from shared.protocol.keys import Keys

    session = connect(args.connect or DEFAULT_ENDPOINT)
    bus = Bus(session, Keys(args.site), "cli", f"cli-{new_id()[:6]}")
    try:
        yield bus
    finally:
        bus.close()
        session.close()


def _table(header: tuple[str, ...], rows: list[tuple]) -> None:
    from beamlock.cli import print_table

    print_table(header, rows)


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


def _median_lost(e) -> tuple[str, str]:
    """The held-out evaluation's two columns: median MAE over its episodes, and episodes lost (of all)."""
    from services.training import evaluation

    median, lost, episodes, _ = evaluation(e)
    return (f"{median:.4f}" if median is not None else "-",
            f"{lost}/{episodes}" if lost is not None and episodes is not None else "-")


# What the held-out evaluation's columns are, in every table (jobs, model list).
EVAL_COLUMNS = ("median MAE deg", "lost", "eff")


def _job_row(j: JobSummary) -> tuple:
    last = j.curve[-1] if j.curve else None
    median, lost = _median_lost(last) if last is not None else ("-", "-")
    eff = f"{last.efficiency:.3f}" if last is not None and last.efficiency is not None else "-"
    return (j.job_id, j.policy, j.state, j.worker, j.attempt, f"{j.timesteps}/{j.total}", median, lost,
            eff, j.name, j.reason)


def cmd_jobs(args) -> int:
    from services import training

    with _bus(args) as bus:
        if args.cancel:
            print(training.cancel(bus, args.cancel))
            return 0
        listing = training.jobs(bus)
    if args.json:
        print(json.dumps(msgspec.to_builtins(listing)))
        return 0
    if not listing:
        print("no jobs")
        return 0
    _table(("job", "policy", "state", "worker", "try", "steps", *EVAL_COLUMNS, "model", "note"),
           [_job_row(j) for j in listing])
    return 0


def cmd_train_remote(args) -> int:
    """Submit the job; follow it (unless --detach) to its end; exit 0 only when its model is registered."""
    from services import training
    from shared.protocol.messages import TrainJob

    command = "beamlock " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[0].endswith("beamlock") else ""
    job = TrainJob(policy=args.policy, timesteps=args.timesteps, seed=args.seed, eval_every=args.eval_every,
                   name=args.name or "", worker=args.worker or "", command=command[:1024],
                   overrides={"env": dict(args.env)} if args.env else {}).validate()
    with _bus(args) as bus:
        job_id, worker = training.submit(bus, job)
        print(f"job {job_id}: {args.policy}, {args.timesteps} steps, on worker {worker}", flush=True)
        if args.detach:
            return 0
        t0 = time.monotonic()

        def show(entry: JobSummary) -> None:
            last = entry.curve[-1] if entry.curve else None
            bits = [f"{time.monotonic() - t0:6.1f} s", entry.state, f"on {entry.worker}",
                    f"{entry.timesteps}/{entry.total} steps"]
            if last is not None:
                bits.append(f"held-out {training.held_out(last)}, efficiency {last.efficiency or 0:.3f}, "
                            f"{last.steps_per_s or 0:.0f} steps/s")
            if entry.reason:
                bits.append(entry.reason)
            if not args.quiet or entry.state != "running":
                print("job " + job_id + ": " + "; ".join(bits), flush=True)

        try:
            end = training.follow_job(bus, job_id, show)
        except KeyboardInterrupt:
            print(f"\njob {job_id} goes on on its worker; `beamlock jobs --cancel {job_id}` ends it", file=sys.stderr)
            return 130
    if end.state != "done":
        print(f"job {job_id} {end.state}: {end.reason}", file=sys.stderr)
        return 1
    print(f"job {job_id} done: model {end.model} registered (use it: beamlock model use {end.model})")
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
    _table(("model", "policy", "timesteps", *EVAL_COLUMNS, "bytes"),
           [(m["name"], m["policy"], m.get("timesteps") or "-", *_median_lost(m.get("eval", {})),
             f"{m['eval']['efficiency']:.3f}" if m.get("eval", {}).get("efficiency") is not None else "-",
             m["bytes"]) for m in listing])
    print("(the held-out evaluation of the training environment: the median over its episodes of each one's "
          "MAE, and the episodes that lost their target)")
    return 0


def add_parsers(sub, common) -> None:
    wk = sub.add_parser("workers", help="the training workers: device, cores, idle or busy, the job they run")
    common(wk)
    wk.add_argument("--wait", type=real(0.0, 3600.0, open_lo=True), default=2.0, help="seconds to collect the workers' answers")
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


def cmd_tune_remote(args) -> int:
    """One study on N idle workers through Optuna's gRPC storage proxy (started here unless
    --storage names one); then, with --train-best, its best trial trained on a worker and registered."""
    from services import training
    from services.control import ClientError
    from shared.protocol.messages import TrainJob
    from shared.paths import runs_dir

    storage = args.storage
    if storage and not storage.startswith("grpc://"):
        raise ValueError("tune --remote shares its study through a study server: give --storage grpc://HOST:PORT, "
                         "or none to start one here")
    server = None
    with _bus(args) as bus:
        idle = [w.worker for w in training.workers(bus, 2.0) if not w.busy]
        n = args.workers or len(idle)
        if n < 1 or len(idle) < n:
            raise ClientError(f"{n or 'any'} worker(s) asked for, {len(idle)} idle"
                              + (f" ({', '.join(idle)})" if idle else "; start one: python -m trainer_svc.worker"))
        try:
            if storage is None:
                from trainer_svc.study_server import StudyServer

                server = StudyServer(runs_dir() / "tune" / f"{args.study}.db", bus, host=args.proxy_host,
                                     port=args.proxy_port)
                storage = server.url
            print(f"study {args.study} at {storage}: {args.trials} complete trials of {args.timesteps} steps "
                  f"on {n} worker(s)", flush=True)
            job_ids = _submit_all(bus, args, storage, idle[:n])
            t0 = time.monotonic()
            ends = _follow_all(bus, job_ids, t0, quiet=args.quiet)
            out = _study_summary(server.storage if server else storage, args.study)
            if server is not None:
                out["stale_failed"] = server.failed
            if args.json:
                print(json.dumps(out | {"jobs": {e.job_id: e.state for e in ends}}))
            else:
                print(f"study {out['study']}: {out['trials']} trials, {out['complete']} complete, {out['pruned']} "
                      f"pruned, {out['failed']} failed; best (mean held-out) MAE {out['best_mae_deg']} deg with {out['best_params']} "
                      f"({time.monotonic() - t0:.0f} s)")
            if any(e.state != "done" for e in ends):
                print("jobs not done: " + "; ".join(f"{e.job_id} {e.state}: {e.reason}" for e in ends
                                                    if e.state != "done"), file=sys.stderr)
                return 1
            if args.train_best:
                if out["best_params"] is None:
                    raise ClientError(f"study {args.study} has no complete trial to train")
                job = TrainJob(policy=args.policy, timesteps=args.best_timesteps, eval_every=max(1, args.best_timesteps // 10),
                               name=args.train_best, overrides=out["best_params"],
                               command=f"beamlock tune --remote --study {args.study} --train-best {args.train_best}")
                job_id, worker = training.submit(bus, job.validate())
                print(f"job {job_id}: the best trial, {args.best_timesteps} steps, on {worker}", flush=True)
                end = training.follow_job(bus, job_id)
                if end.state != "done":
                    print(f"job {job_id} {end.state}: {end.reason}", file=sys.stderr)
                    return 1
                print(f"job {job_id} done: model {end.model} registered")
        finally:
            if server is not None:
                server.close()
    return 0


def _submit_all(bus, args, storage: str, workers: list[str]) -> list[str]:
    """One tune job per worker, or none: a refused one cancels those already started."""
    from services import training
    from services.control import ClientError
    from shared.protocol.messages import TrainJob

    started: list[str] = []
    try:
        for i, worker in enumerate(workers):
            job = TrainJob(policy=args.policy, timesteps=args.timesteps, seed=(args.seed or 0) + i,
                           eval_every=max(1, args.timesteps // 4), worker=worker, kind="tune", study=args.study,
                           storage=storage, complete_trials=args.trials, prune_above=args.prune_above,
                           command=f"beamlock tune --remote --study {args.study}")
            job_id, _ = training.submit(bus, job.validate())
            started.append(job_id)
            print(f"job {job_id}: trials on {worker}", flush=True)
    except ClientError:
        for job_id in started:
            try:
                training.cancel(bus, job_id)
            except ClientError:
                pass
        raise
    return started


def _follow_all(bus, job_ids: list[str], t0: float, quiet: bool = False) -> list[JobSummary]:
    from services import training

    ended: dict[str, JobSummary] = {}
    seen: dict[str, tuple] = {}
    while len(ended) < len(job_ids):
        for j in training.jobs(bus):
            if j.job_id not in job_ids or j.job_id in ended:
                continue
            now = (j.state, j.worker, j.attempt)
            if now != seen.get(j.job_id) and (not quiet or j.state != "running"):
                print(f"{time.monotonic() - t0:6.1f} s job {j.job_id}: {j.state} on {j.worker}"
                      + (f" (attempt {j.attempt})" if j.attempt > 1 else "")
                      + (f"; {j.reason}" if j.reason else ""), flush=True)
            seen[j.job_id] = now
            if j.state in ("done", "failed", "cancelled"):
                ended[j.job_id] = j
        time.sleep(1.0)
    return [ended[i] for i in job_ids]


def _study_summary(storage, study: str) -> dict:
    import optuna

    from trainer_svc import tune

    return tune.summary(optuna.load_study(study_name=study, storage=tune.make_storage(storage)
                                          if isinstance(storage, str) else storage))
