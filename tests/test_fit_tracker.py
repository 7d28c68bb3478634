"""The fit tracker (agent_svc/policies/fit.py), n dishes at once: it tracks and adapts, it leaves a
dish whose dwells cannot pin the centre down as it was, and the live policies on it (`fit`, the
`rl` corrector) are its n = 1 view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent_svc.policies.base import Dwell, StepInput
from agent_svc.policies.fit import FitBatch, FitPolicy, FitSettings, ln_noise_sd
from shared.physics import beam, coords

BW = 2.0
STEP_S = 14.0
SCAN_DT = (1.5, 5.0, 8.5)  # scan dwell mid-times within a step; the aim dwell at 12 s


def scan_points(centre: np.ndarray, radius: float) -> np.ndarray:
    """Three points (n, 3, 2) on a circle of `radius` (sky offsets) around each centre (n, 2)."""
    ang = np.radians([90.0, 210.0, 330.0])
    u, v = radius * np.cos(ang), radius * np.sin(ang)
    x, y = coords.from_local_offsets(centre[:, None, 0], centre[:, None, 1], u[None], v[None])
    return np.stack([x, y], axis=-1)


def measured_snr(points: np.ndarray, target: np.ndarray, rng) -> np.ndarray:
    err = coords.separation_deg(points[..., 0], points[..., 1], target[..., 0], target[..., 1])
    return 800.0 * rng.uniform(0.95, 1.0, size=err.shape) * beam.gain(err, BW)


def test_the_trackers_track_with_the_adaptation_running_both_ways():
    n, rng = 24, np.random.default_rng(11)
    start = rng.uniform(-70, 70, (n, 2))
    vel = rng.normal(0, 0.01, (n, 2))
    batch = FitBatch(n)
    t0 = np.zeros(n)
    batch.reset(start + rng.normal(0, 0.3, (n, 2)), t0, vel * 0.5)
    aim = batch.position_at(t0)
    prev_xy, prev_snr, prev_t = aim, measured_snr(aim[:, None], start[:, None], rng)[:, 0], t0
    wobble = rng.uniform(0, 0.3, n)  # some targets manoeuvre, so their NIS runs high and q rises
    rose = fell = np.zeros(n, dtype=bool)
    for step in range(120):
        base = step * STEP_S
        t_scan = base + np.array(SCAN_DT)[None].repeat(n, 0)
        target = (start[:, None] + vel[:, None] * t_scan[..., None]
                  + wobble[:, None, None] * np.sin(t_scan[..., None] / 300.0 + np.arange(2)))
        pts = scan_points(prev_xy, 1.0) + rng.normal(0, 0.002, (n, 3, 2))  # encoder jitter
        snr = measured_snr(pts, target, rng)
        t_aim = np.full(n, base + 12.0)
        q_before = batch.kf.q
        got = batch.aim(pts, snr, t_scan, t_aim, BW, prev_xy, prev_snr, prev_t)
        rose, fell = rose | (batch.kf.q > q_before), fell | (batch.kf.q < q_before)
        truth = start + vel * t_aim[:, None] + wobble[:, None] * np.sin(t_aim[:, None] / 300.0 + np.arange(2))
        prev_xy, prev_t = got, t_aim
        prev_snr = measured_snr(got[:, None], truth[:, None], rng)[:, 0]
    assert rose.sum() >= 3 and fell.sum() >= 3  # the adaptation moved q both ways, in several trackers
    assert np.median(np.hypot(*(got - truth).T)) < 0.05  # and they tracked
    assert np.median(np.hypot(*(batch.velocity - vel).T)) < 0.005  # and learned the rates


CASES = ("normal", "nan_scan", "too_few", "inf_and_no_prev", "same_point", "near_line", "far_fit",
         "backwards", "huge_snr", "edge_of_sky")


def adversarial_step(case: str, centre, t_kf, base, rng):
    """One tracker's dwells (scan X/Y (3, 2), SNR (3,), times (3,), prev X/Y, SNR, time) for a case."""
    pts = scan_points(centre[None], rng.uniform(0.2, 1.5))[0]
    snr = 800.0 * rng.uniform(0.5, 1.0, 3)
    t = base + np.array(SCAN_DT)
    prev_xy, prev_snr, prev_t = centre + rng.normal(0, 0.05, 2), 800.0 * rng.uniform(0.8, 1.0), base - 2.0
    if case == "nan_scan":                  # 3 usable rows left: the fit goes on
        snr[0] = math.nan
    elif case == "too_few":                 # a zero and a negative SNR: 2 usable rows, no fit
        snr[0], snr[1] = 0.0, -5.0
    elif case == "inf_and_no_prev":         # inf and a missing previous aim: 2 usable rows
        snr[2], prev_snr = math.inf, math.nan
    elif case == "same_point":              # every dwell at one place: singular normal equations
        pts[:] = centre
        prev_xy, prev_t = centre, t[0]
        t[:] = t[0]
    elif case == "near_line":               # on one line, to 1e-9 deg: ill-conditioned
        pts = centre + np.outer([-1.0, 0.0, 1.0], [0.6, 0.8]) + np.array([[0, 0], [1e-9, 0], [0, 0]])
        prev_xy = centre + np.array([1.2, 1.6])
    elif case == "far_fit":                 # levels that put the centre far outside the circle: capped
        snr[:] = (1e-6, 5e3, 1.0)
    elif case == "backwards":               # dwells before the filter's time: predict with no process noise
        t = t_kf - 30.0 + np.array(SCAN_DT)
        prev_t = t[0] - 2.0
    elif case == "huge_snr":
        snr *= 1e250
    elif case == "edge_of_sky":             # large X, where a step in Y is worth cos X on the sky
        pts[:, 0] = np.clip(pts[:, 0], None, 89.0)
    return pts, snr, t, prev_xy, prev_snr, prev_t


SKIPPED = {"too_few", "inf_and_no_prev", "same_point"}  # no fit: the filter stays as it was


@pytest.mark.parametrize("case", CASES)
def test_what_each_kind_of_dwells_does_to_the_filter(case):
    """One step of each case beside a normal one: a case that cannot pin the centre down leaves its
    filter exactly as it was; a fit far outside the scan moves the estimate at most the largest jump;
    every other case folds in, and nothing turns to NaN."""
    rng = np.random.default_rng(CASES.index(case))
    start = np.array([[20.0, -30.0], [87.0 if case == "edge_of_sky" else 20.0, -30.0]])
    batch = FitBatch(2)
    batch.reset(start, np.full(2, 100.0))
    before = batch.kf.s.copy(), batch.kf.P.copy(), batch.kf.t.copy()
    base = 100.0 + STEP_S
    rows = [adversarial_step(c, start[i], 100.0, base, rng) for i, c in enumerate(("normal", case))]
    pts, snr, t, prev_xy, prev_snr, prev_t = (np.array(c) for c in zip(*rows))
    with np.errstate(all="ignore"):
        got = batch.aim(pts, snr, t, t[:, -1] + 3.5, BW, prev_xy, prev_snr, prev_t)
    assert np.isfinite(got).all() and np.isfinite(batch.kf.s).all() and np.isfinite(batch.kf.P).all()
    assert batch.kf.t[0] == pytest.approx(np.mean(t[0]))  # the normal one fitted, whatever its neighbour did
    moved = np.hypot(*(batch.kf.s[1, :2] - before[0][1, :2]))
    if case in SKIPPED:
        np.testing.assert_array_equal(batch.kf.s[1], before[0][1])
        np.testing.assert_array_equal(batch.kf.P[1], before[1][1])
        assert batch.kf.t[1] == before[2][1]
    else:
        assert batch.kf.t[1] == pytest.approx(np.mean(t[1]))
        assert moved <= FitSettings().max_jump_deg + 1e-9
    if case == "backwards":  # no process noise backwards: the covariance only shrinks
        assert np.trace(batch.kf.P[1]) < np.trace(before[1][1])


def test_a_tracker_with_unreadable_positions_is_left_as_it_was_and_the_others_go_on():
    """NaN positions leave that tracker as it was; the others go on."""
    batch = FitBatch(2)
    batch.reset(np.array([[10.0, 20.0], [10.0, 20.0]]), np.zeros(2))
    before = batch.kf.s.copy(), batch.kf.P.copy()
    pts = np.repeat(scan_points(np.array([[10.3, 20.1]]), 1.0), 2, axis=0)
    pts[0, 1, 0] = math.nan
    snr = measured_snr(pts, np.array([[[10.3, 20.1]]]), np.random.default_rng(0))
    t = np.repeat(np.array([list(SCAN_DT)]), 2, axis=0)
    batch.aim(pts, snr, t, np.full(2, 12.0), BW)
    assert np.array_equal(batch.kf.s[0], before[0][0]) and np.array_equal(batch.kf.P[0], before[1][0])
    assert np.hypot(*(batch.kf.s[1, :2] - (10.3, 20.1))) < 0.05  # the other one fitted and moved


def test_the_live_policy_is_one_row_of_the_batch_including_a_step_with_no_previous_aim():
    rng = np.random.default_rng(2)
    settings = FitSettings(ln_noise_sd=ln_noise_sd(0.9))
    fit, batch = FitPolicy(ln_noise_sd=ln_noise_sd(0.9)), FitBatch(2, settings)
    fit.reset(30.0, -40.0, 100.0, (0.003, -0.002))
    batch.reset(np.array([[30.0, -40.0], [0.0, 10.0]]), np.full(2, 100.0), np.array([[0.003, -0.002], [0.0, 0.0]]))
    target = np.array([30.4, -40.2])
    prev = None
    for step in range(30):
        base = 100.0 + step * STEP_S
        plan = fit.scan_plan(base)
        pts = scan_points(np.array([[plan.x_deg, plan.y_deg]]), 0.8)[0]
        truth = target + np.array([0.003, -0.002]) * (base - 100.0)
        snr = measured_snr(pts[None], truth[None, None], rng)[0]
        scans = [Dwell(*pts[k], snr[k], 10 * math.log10(snr[k]), base + SCAN_DT[k]) for k in range(3)]
        want = fit.aim(StepInput(scans, prev, base + 12.0, None, BW))
        two = lambda a, b: np.stack([a, b])  # noqa: E731  (row 1: a source at rest at (0, 10))
        t_scan = np.array(SCAN_DT) + base
        args = (two(pts, scan_points(np.array([[0.0, 10.0]]), 0.8)[0]), two(snr, np.full(3, 800.0)), two(t_scan, t_scan),
                np.full(2, base + 12.0), BW)
        if prev is not None:
            args += (np.array([[prev.x_deg, prev.y_deg], [0.0, 10.0]]), np.array([prev.snr_linear, 800.0]),
                     np.full(2, prev.t))
        got = batch.aim(*args)
        assert tuple(got[0]) == want
        np.testing.assert_array_equal(batch.velocity[0], fit.batch.velocity[0])
        prev = Dwell(*want, 700.0, 28.5, base + 12.0)
    assert np.hypot(*(np.array(want) - truth)) < 0.05


def test_the_live_rl_policy_runs_the_batched_tracker_as_fitpolicy_would():
    from agent_svc.policies import make_policy
    from agent_svc.policies.rl import AssistedRLPolicy

    from shared.paths import MODELS

    pol = make_policy("rl", 1.0, model=str(MODELS / "rl-fit"))  # the fit tracker's corrector
    assert isinstance(pol, AssistedRLPolicy) and isinstance(pol.fit, FitBatch)
    fit = FitPolicy()
    pol.reset(-20.0, 35.0, 0.0, (0.001, 0.002))
    fit.reset(-20.0, 35.0, 0.0, (0.001, 0.002))
    rng = np.random.default_rng(9)
    prev = Dwell(-20.0, 35.0, 750.0, 28.7, -2.0)
    for step in range(12):
        base = step * STEP_S
        plan = pol.scan_plan(base)
        pts = scan_points(np.array([[plan.x_deg, plan.y_deg]]), plan.radius_deg)[0]
        snr = measured_snr(pts[None], np.array([[[-19.8, 35.1]]]) + 0.001 * base, rng)[0]
        step_in = StepInput([Dwell(*pts[k], snr[k], 0.0, base + SCAN_DT[k]) for k in range(3)], prev,
                            base + 12.0, None, BW)
        aim = pol.aim(step_in)
        assert tuple(pol.pred[0]) == fit.aim(step_in)
        prev = Dwell(*aim, 700.0, 28.5, base + 12.0)


