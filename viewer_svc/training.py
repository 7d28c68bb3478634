"""What the page shows of training: the workers, the jobs with their learning curves, and the
registry's models.  A small typed core with no network and no viser (unit-tested on its own):
the service feeds it the board's and the workers' answers and the progress telemetry."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from shared.protocol.messages import JobSummary, TrainingProgress, WorkerState

MAX_CURVES = 16   # jobs whose curves are kept (the latest)
MAX_POINTS = 500  # evaluations per curve


@dataclass
class TrainingView:
    lock: threading.Lock = field(default_factory=threading.Lock)
    workers: list[WorkerState] = field(default_factory=list)
    jobs: list[JobSummary] = field(default_factory=list)
    models: list[dict] = field(default_factory=list)
    curves: dict[str, list[tuple[int, float, float]]] = field(default_factory=dict)  # job -> (steps, MAE, eff)
    version: int = 0

    def on_progress(self, p: TrainingProgress) -> None:
        if not p.job_id or p.mae_deg is None:
            return
        with self.lock:
            curve = self.curves.setdefault(p.job_id, [])
            while len(self.curves) > MAX_CURVES:
                del self.curves[next(iter(self.curves))]  # the oldest job's
            # A tune job's trials each start from 0: the curve is per job, in the order they came.
            curve.append((p.timesteps, p.mae_deg, p.efficiency if p.efficiency is not None else float("nan")))
            del curve[:-MAX_POINTS]
            self.version += 1

    def on_listing(self, workers: list[WorkerState], jobs: list[JobSummary], models: list[dict]) -> None:
        with self.lock:
            if (workers, jobs, models) != (self.workers, self.jobs, self.models):
                self.workers, self.jobs, self.models = workers, jobs, models
                self.version += 1
            for j in jobs:  # the board's curve, where this page missed the telemetry (it started later)
                if j.curve and len(j.curve) > len(self.curves.get(j.job_id, [])):
                    self.curves[j.job_id] = [(c.timesteps, c.mae_deg,
                                              c.efficiency if c.efficiency is not None else float("nan"))
                                             for c in j.curve[-MAX_POINTS:]]
                    self.version += 1

    def shown_job(self) -> str | None:
        """The job whose curve the page draws: the latest running one, else the latest with a curve."""
        with self.lock:
            running = [j.job_id for j in self.jobs if j.state == "running" and j.job_id in self.curves]
            if running:
                return running[-1]
            return next(reversed(self.curves), None) if self.curves else None

    def curve(self, job_id: str) -> tuple[np.ndarray, np.ndarray, str]:
        """(x, MAE in deg, what x is) of a job: its training steps, or for a tune job, whose trials
        each count from 0, the evaluations in turn."""
        with self.lock:
            pts = list(self.curves.get(job_id, []))
        steps = np.array([p[0] for p in pts], float)
        mae = np.array([p[1] for p in pts], float)
        if steps.size and np.all(np.diff(steps) >= 0):
            return steps, mae, "training steps"
        return np.arange(1.0, steps.size + 1), mae, "evaluation (trials in turn)"

    def model_names(self) -> list[str]:
        with self.lock:
            return [m["name"] for m in self.models]

    def markdown(self) -> str:
        with self.lock:
            workers, jobs = list(self.workers), list(self.jobs)
        lines = ["**Workers**", ""]
        if not workers:
            lines.append("none connected (`python -m trainer_svc.worker --connect ENDPOINT`)")
        else:
            lines += ["| worker | device | cores | state |", "|---|---|---|---|"]
            lines += [f"| {w.worker} | {w.device} | {w.cores} | "
                      + (f"busy: {w.job_id} ({w.timesteps}/{w.total})" if w.busy else "idle") + " |" for w in workers]
        lines += ["", "**Jobs**", ""]
        if not jobs:
            lines.append("none (`beamlock train --remote`)")
        else:
            lines += ["| job | policy | state | worker | steps | MAE (deg) |", "|---|---|---|---|---|---|"]
            for j in jobs[-8:]:
                last = j.curve[-1].mae_deg if j.curve else None
                lines.append(f"| {j.job_id} | {j.policy} | {j.state} | {j.worker} | "
                             f"{j.timesteps}/{j.total} | {'-' if last is None else f'{last:.4f}'} |")
        return "\n".join(lines)
