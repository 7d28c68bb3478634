"""The page's training core and the SNR map image, without a browser or a bus."""

from __future__ import annotations

import numpy as np

import msgspec

from shared.protocol.messages import JobSummary, TrainingProgress, WorkerState
from viewer_svc import snr_map
from viewer_svc.training import MAX_CURVES, TrainingView


def progress(job, steps, mae, eff=0.9):
    return TrainingProgress(run=f"job-{job}", policy="rl", timesteps=steps, total=10_000, mae_deg=mae, job_id=job,
                            worker="w1", efficiency=eff)


def summary(job_id: str, state: str, **fields) -> JobSummary:
    """A board entry as trainer.jobs carries it (the fields a test does not set: a job just started)."""
    return msgspec.convert({"job_id": job_id, "policy": "rl", "name": f"rl-{job_id}", "state": state, "worker": "w1",
                            "attempt": 1, "submitted_t": 0.0, "started_t": 0.0, "ended_t": None, "reason": "",
                            "timesteps": 0, "total": 100, "checkpoint_timesteps": 0, "resumed_from": [],
                            "curve": [], "model": "", "events": [], **fields}, JobSummary)


def test_curves_follow_the_progress_and_the_running_job_is_shown():
    tv = TrainingView()
    tv.on_progress(TrainingProgress(run="local", policy="rl", timesteps=5, total=9, mae_deg=0.1))  # no job: ignored
    tv.on_progress(progress("a", 100, 0.05))
    tv.on_progress(progress("a", 200, 0.03))
    tv.on_progress(progress("b", 100, 0.07))
    x, mae, what = tv.curve("a")
    assert list(x) == [100, 200] and list(mae) == [0.05, 0.03] and what == "training steps"
    assert tv.shown_job() == "b"  # the latest with a curve, while none runs
    tv.on_listing([WorkerState(worker="w1", host="h", device="cpu", cores=2, busy=True, job_id="a")],
                  [summary("a", "running"), summary("b", "done")],
                  [{"name": "rl"}])
    assert tv.shown_job() == "a" and tv.model_names() == ["rl"]
    # A tune job's trials each count from 0: drawn by evaluation, in turn.
    tv.on_progress(progress("a", 50, 0.04))
    x, _, what = tv.curve("a")
    assert list(x) == [1, 2, 3] and what.startswith("evaluation")
    for i in range(MAX_CURVES + 3):
        tv.on_progress(progress(f"j{i}", 1, 0.1))
    assert len(tv.curves) == MAX_CURVES and "a" not in tv.curves


def test_the_boards_curve_fills_what_the_page_missed():
    tv = TrainingView()
    curve = [{"timesteps": 100 * i, "mae_deg": 0.1 / i, "efficiency": 0.9} for i in range(1, 4)]
    tv.on_listing([], [summary("x", "done", worker="w", timesteps=300, total=300, curve=curve)], [])
    assert list(tv.curve("x")[0]) == [100, 200, 300]
    md = tv.markdown()
    assert "none connected" in md and "| x | rl | done | w | 300/300 | 0.0333 |" in md


def test_the_snr_map_is_interpolated_where_it_was_measured():
    rng = np.random.default_rng(1)
    dx, dy = rng.uniform(-1, 1, 600), rng.uniform(-1, 1, 600)
    snr = 30 - 6 * (dx**2 + dy**2)
    g = snr_map.grid(dx, dy, snr, half_deg=3.0, n=41)
    centre = g[20, 20]
    assert abs(centre - 30) < 0.5 and np.isnan(g[0, 0])  # the peak where the dwells are; nothing far off
    assert g[20, 27] < centre  # lower away from the centre (x = +0.9 deg)
    assert snr_map.grid([0, 1], [0, 1], [1, 2], 3.0) is None
    img = snr_map.render(g, 3.0, 0.0, 30.0, 2.0, 600)
    assert img.dtype == np.uint8 and img.shape == (340, 420, 3) and img.std() > 20
    empty = snr_map.render(None, 3.0, 0.0, 30.0, 2.0, 0)
    assert empty.shape == img.shape and not np.array_equal(empty, img)
