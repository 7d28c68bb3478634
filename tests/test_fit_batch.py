"""The batched fit tracker (agent_svc/policies/fit_batch.py) against n scalar FitPolicy instances, and the
two users built on it: the training environment's `assisted` mode and the live `rl` policy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent_svc.policies.base import Dwell, StepInput
from agent_svc.policies.fit import FitPolicy, cap_jump, fit_beam_centre, ln_noise_sd
from agent_svc.policies.fit_batch import FitBatch
from shared import beam, coords

BW = 2.0
STEP_S = 14.0
SCAN_DT = (1.5, 5.0, 8.5)  # scan dwell mid-times within a step; the aim dwell at 12 s
TOL = 1e-9


class ScalarTrackers:
    """The reference: n FitPolicy instances in a Python loop (what the environment ran before the batch),
    with FitBatch's interface so the environment can run on either."""

    def __init__(self, n: int, **kwargs):
        self.fits = [FitPolicy(**kwargs) for _ in range(n)]

    def reset(self, xy, t, velocity=None):
        v = np.zeros((len(self.fits), 2)) if velocity is None else velocity
        for i, f in enumerate(self.fits):
            f.reset(float(xy[i, 0]), float(xy[i, 1]), float(t[i]), (float(v[i, 0]), float(v[i, 1])))

    def aim(self, scan_xy, scan_snr, scan_t, t_aim, bw, prev_xy=None, prev_snr=None, prev_t=None):
        out = np.empty((len(self.fits), 2))
        for i, f in enumerate(self.fits):
            scans = [Dwell(float(scan_xy[i, k, 0]), float(scan_xy[i, k, 1]), float(scan_snr[i, k]), 0.0,
                           float(scan_t[i, k])) for k in range(scan_xy.shape[1])]
            prev = None if prev_snr is None else Dwell(float(prev_xy[i, 0]), float(prev_xy[i, 1]),
                                                       float(prev_snr[i]), 0.0, float(prev_t[i]))
            out[i] = f.aim(StepInput(scans, prev, float(t_aim[i]), None, bw))
        return out

    @property
    def velocity(self):
        return np.array([f.kf.velocity for f in self.fits])

    def state(self):
        return (np.array([f.kf.s for f in self.fits]), np.array([f.kf.P for f in self.fits]),
                np.array([f.kf.t for f in self.fits]), np.array([f.kf.q for f in self.fits]),
                np.array([f.nis for f in self.fits]))


def assert_same_state(batch: FitBatch, ref: ScalarTrackers) -> None:
    s, P, t, q, nis = ref.state()
    np.testing.assert_allclose(batch.s, s, rtol=0, atol=TOL)
    np.testing.assert_allclose(batch.P, P, rtol=TOL, atol=1e-15)
    np.testing.assert_allclose(batch.t, t, rtol=0, atol=TOL)
    np.testing.assert_allclose(batch.q, q, rtol=TOL, atol=0)
    np.testing.assert_allclose(batch.nis, nis, rtol=TOL, atol=0)


def scan_points(centre: np.ndarray, radius: float) -> np.ndarray:
    """Three points (n, 3, 2) on a circle of `radius` (sky offsets) around each centre (n, 2)."""
    ang = np.radians([90.0, 210.0, 330.0])
    u, v = radius * np.cos(ang), radius * np.sin(ang)
    x, y = coords.from_local_offsets(centre[:, None, 0], centre[:, None, 1], u[None], v[None])
    return np.stack([x, y], axis=-1)


def measured_snr(points: np.ndarray, target: np.ndarray, rng) -> np.ndarray:
    err = coords.separation_deg(points[..., 0], points[..., 1], target[..., 0], target[..., 1])
    return 800.0 * rng.uniform(0.95, 1.0, size=err.shape) * beam.gain(err, BW)


def test_batch_tracks_like_n_scalar_trackers_over_many_steps_with_the_adaptation_running():
    n, rng = 24, np.random.default_rng(11)
    start = rng.uniform(-70, 70, (n, 2))
    vel = rng.normal(0, 0.01, (n, 2))
    batch, ref = FitBatch(n), ScalarTrackers(n)
    t0 = np.zeros(n)
    batch.reset(start + rng.normal(0, 0.3, (n, 2)), t0, vel * 0.5)
    ref.reset(batch.s[:, :2], t0, vel * 0.5)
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
        q_before = batch.q
        got = batch.aim(pts, snr, t_scan, t_aim, BW, prev_xy, prev_snr, prev_t)
        want = ref.aim(pts, snr, t_scan, t_aim, BW, prev_xy, prev_snr, prev_t)
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
        assert_same_state(batch, ref)
        rose, fell = rose | (batch.q > q_before), fell | (batch.q < q_before)
        np.testing.assert_allclose(batch.velocity, ref.velocity, rtol=0, atol=TOL)
        truth = start + vel * t_aim[:, None] + wobble[:, None] * np.sin(t_aim[:, None] / 300.0 + np.arange(2))
        prev_xy, prev_t = got, t_aim
        prev_snr = measured_snr(got[:, None], truth[:, None], rng)[:, 0]
    assert rose.sum() >= 3 and fell.sum() >= 3  # the adaptation moved q both ways, in several trackers
    assert np.median(np.hypot(*(got - truth).T)) < 0.05  # and it tracked: the comparison was not of lost trackers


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


def test_batch_matches_scalar_trackers_on_adversarial_dwells():
    n = len(CASES)
    rng = np.random.default_rng(5)
    batch, ref = FitBatch(n), ScalarTrackers(n)
    start = rng.uniform(-60, 60, (n, 2))
    start[CASES.index("edge_of_sky"), 0] = 87.0
    batch.reset(start, np.zeros(n))
    ref.reset(start, np.zeros(n))
    seen = {"skipped": 0, "capped": 0, "fitted": 0}
    for step in range(40):
        base = step * STEP_S
        rows = []
        for i in range(n):
            case = CASES[(i + step) % n]
            if CASES[i] == "edge_of_sky":
                case = "edge_of_sky" if step % 3 else "far_fit"
            rows.append(adversarial_step(case, batch.position_at(np.array([base]).repeat(n))[i],
                                         ref.fits[i].kf.t, base, rng))
        pts, snr, t, prev_xy, prev_snr, prev_t = (np.array(c) for c in zip(*rows))
        for i, f in enumerate(ref.fits):   # what the scalar code will do with each tracker's dwells
            dwells = [Dwell(*pts[i, k], snr[i, k], 0.0, t[i, k]) for k in range(3)] + \
                     [Dwell(*prev_xy[i], prev_snr[i], 0.0, prev_t[i])]
            t_ref = float(np.mean(t[i]))
            x0, y0 = f.kf.position_at(t_ref)
            fit = fit_beam_centre(dwells, x0, y0, t_ref, f.kf.velocity, BW, f.ln_noise_sd)
            if fit is None:
                seen["skipped"] += 1
            else:
                seen["fitted"] += 1
                seen["capped"] += not np.allclose(cap_jump(*fit, x0, y0, f.max_jump)[0], fit[0])
        t_aim = t[:, -1] + 3.5
        with np.errstate(all="ignore"):
            got = batch.aim(pts, snr, t, t_aim, BW, prev_xy, prev_snr, prev_t)
        want = ref.aim(pts, snr, t, t_aim, BW, prev_xy, prev_snr, prev_t)
        np.testing.assert_allclose(got, want, rtol=0, atol=TOL)
        assert_same_state(batch, ref)
    assert min(seen.values()) >= 10, seen  # every branch was taken, many times


def test_a_tracker_with_unreadable_positions_is_left_as_it_was_and_the_others_go_on():
    """The one deliberate difference: the scalar fit raises on NaN positions; the batch skips that tracker."""
    batch = FitBatch(2)
    batch.reset(np.array([[10.0, 20.0], [10.0, 20.0]]), np.zeros(2))
    before = batch.s.copy(), batch.P.copy()
    pts = np.repeat(scan_points(np.array([[10.3, 20.1]]), 1.0), 2, axis=0)
    pts[0, 1, 0] = math.nan
    snr = measured_snr(pts, np.array([[[10.3, 20.1]]]), np.random.default_rng(0))
    t = np.repeat(np.array([list(SCAN_DT)]), 2, axis=0)
    batch.aim(pts, snr, t, np.full(2, 12.0), BW)
    assert np.array_equal(batch.s[0], before[0][0]) and np.array_equal(batch.P[0], before[1][0])
    assert np.hypot(*(batch.s[1, :2] - (10.3, 20.1))) < 0.05  # the other one fitted and moved


def test_one_tracker_on_live_steps_is_fitpolicy_including_a_step_with_no_previous_aim():
    rng = np.random.default_rng(2)
    fit, one = FitPolicy(ln_noise_sd=ln_noise_sd(0.9)), FitBatch(1, ln_noise_sd=ln_noise_sd(0.9))
    fit.reset(30.0, -40.0, 100.0, (0.003, -0.002))
    one.reset(np.array([[30.0, -40.0]]), np.array([100.0]), np.array([[0.003, -0.002]]))
    target = np.array([30.4, -40.2])
    prev = None
    for step in range(30):
        base = 100.0 + step * STEP_S
        centre = np.array([fit.kf.position_at(base)])
        pts = scan_points(centre, 0.8)[0]
        truth = target + np.array([0.003, -0.002]) * (base - 100.0)
        snr = measured_snr(pts[None], truth[None, None], rng)[0]
        scans = [Dwell(*pts[k], snr[k], 10 * math.log10(snr[k]), base + SCAN_DT[k]) for k in range(3)]
        step_in = StepInput(scans, prev, base + 12.0, None, BW)
        want = fit.aim(step_in)
        got = one.aim_step(step_in)
        assert got.shape == (1, 2)
        np.testing.assert_allclose(got[0], want, rtol=0, atol=TOL)
        np.testing.assert_allclose(one.velocity[0], fit.kf.velocity, rtol=0, atol=TOL)
        prev = Dwell(*want, 700.0, 28.5, base + 12.0)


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
        np.testing.assert_allclose(pol.pred[0], fit.aim(step_in), rtol=0, atol=TOL)
        prev = Dwell(*aim, 700.0, 28.5, base + 12.0)


@pytest.mark.parametrize("seed", [0, 3])
def test_assisted_env_gives_what_the_per_env_loop_gave(seed):
    """The same seed gives the same rollout as the scalar trackers in a loop (same RNG draws), through a
    second reset and with random actions, so the batched tracker changed nothing but the speed."""
    from trainer_svc.env import EnvConfig, TrackBatch

    cfg = EnvConfig(mode="assisted", episode_steps=20)
    n = 12
    new, old = TrackBatch(n, cfg, seed=seed), TrackBatch(n, cfg, seed=seed)
    assert isinstance(new.tracker, FitBatch)
    old.tracker = ScalarTrackers(n, ln_noise_sd=ln_noise_sd(cfg.sim.snr_acc))
    actions = np.random.default_rng(100 + seed).uniform(-1, 1, (45, n, 3))
    np.testing.assert_allclose(new.reset(), old.reset(), rtol=0, atol=TOL)
    for k, a in enumerate(actions):
        if k == 25:
            np.testing.assert_allclose(new.reset(), old.reset(), rtol=0, atol=TOL)
        got, want = new.step(a), old.step(a)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=0, atol=TOL)
        np.testing.assert_allclose(new.pred, old.pred, rtol=0, atol=TOL)
        np.testing.assert_allclose(new.pred_vel, old.pred_vel, rtol=0, atol=TOL)
    assert np.ptp(new.pred_vel) > 0  # the trackers moved: the comparison was not of idle filters
