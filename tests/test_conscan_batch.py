"""The batched conscan tracker (agent_svc/policies/conscan_batch.py) against n scalar ConscanPolicy
instances, driven through the allocating protocol (scan_plan -> scans -> aim -> aim_at for the
unscanned dwells -> observe_aims) with a synthetic Gaussian beam and the paper's measuring factor."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent_svc.policies.base import Dwell, ScanPlan, StepInput
from agent_svc.policies.conscan import ConscanPolicy
from agent_svc.policies.conscan_batch import ConscanBatch
from agent_svc.policies.move_time import seconds_per_degree
from shared import beam, coords
from shared.observation import scan_offsets_uv

BW = 2.0
MOVE_S, DWELL_S = 2.5, 1.0     # a step: four moves and four dwells, 14 s
STEP_S = 4 * (MOVE_S + DWELL_S)
TOL = 1e-9


def state_of(p: ConscanPolicy) -> dict:
    kf = p.kf
    return {"s": kf.s, "P": kf.P, "t": kf.t, "q": kf.q, "above": p.above, "raise_above": p.raise_above,
            "skips": p.skips, "peak_ln": math.nan if p.peak_ln is None else p.peak_ln, "eph_t": p.eph_t,
            "eph_xy": p.eph_xy, "eph_v": p.eph_v, "eph_samples": p.eph_samples, "lead_s": p.lead_s,
            "radius": p.radius, "lead_growth": p.lead_growth, "move_sums": p.move_sums[0]}


def assert_same_state(batch: ConscanBatch, pols: list[ConscanPolicy]) -> None:
    want = [state_of(p) for p in pols]
    for key in want[0]:
        w = np.array([s[key] for s in want], dtype=float)
        got = np.asarray(getattr(batch, key), dtype=float)
        if key == "P":  # variances from 1 deg^2 down to ~1e-16 (deg/s)^2: relative, with a floor
            np.testing.assert_allclose(got, w, rtol=1e-7, atol=1e-15, err_msg=key)
        elif key == "q":
            np.testing.assert_allclose(got, w, rtol=TOL, atol=0, err_msg=key)
        else:
            np.testing.assert_allclose(got, w, rtol=0, atol=TOL, err_msg=key, equal_nan=True)


def gain_at(points: np.ndarray, target: np.ndarray, rng) -> np.ndarray:
    """Linear SNR of dwells at points (..., 2) on targets (..., 2): a Gaussian beam, U(0.95, 1) factor."""
    err = coords.separation_deg(points[..., 0], points[..., 1], target[..., 0], target[..., 1])
    return 1000.0 * beam.gain(err, BW) * rng.uniform(0.95, 1.0, np.shape(err))


class Sky:
    """Targets for n trackers: even ones on an ephemeris (a curved track) with a pointing offset,
    odd ones without (a wandering walk); offsets jump at scheduled times, small (the jump gate,
    the level alarm) and large (beyond the largest jump: the reacquire branch)."""

    def __init__(self, n: int, rng, steps: int):
        self.n = n
        self.has_eph = np.arange(n) % 2 == 0
        self.start = np.column_stack([rng.uniform(-60, 60, n), rng.uniform(-50, 50, n)])
        self.rate = np.where(self.has_eph[:, None], rng.normal(0, 2e-4, (n, 2)), rng.normal(0, 3e-4, (n, 2)))
        self.wander = np.where(self.has_eph, 0.05, 0.4) * rng.uniform(0.5, 1.0, n)
        self.offset = np.where(self.has_eph[:, None], rng.uniform(-0.4, 0.4, (n, 2)), 0.0)
        self.phase = rng.uniform(0, 6, (n, 2))
        # Jumps mid-step, between the scans and the aim dwell, so the dwells on the estimate see them.
        self.jumps = []
        for i in range(n):
            for k in rng.choice(np.arange(20, steps - 10), size=3, replace=False):
                size = 1.6 if rng.uniform() < 0.4 else rng.uniform(0.25, 0.5)
                a = rng.uniform(0, 2 * math.pi)
                self.jumps.append((i, k * STEP_S + 11.5, size * np.array([math.cos(a), math.sin(a)])))

    def ephemeris(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)[..., None]
        i = (slice(None),) + (None,) * (t.ndim - 2)
        return (self.start[i] + self.rate[i] * t + 0.5 * np.sin(t / 900.0 + self.phase[i]))

    def target(self, t: np.ndarray) -> np.ndarray:
        """Where the source is at t ((n,) or (n, m)), as X/Y (..., 2)."""
        t = np.asarray(t, dtype=float)
        i = (slice(None),) + (None,) * (t.ndim - 1)
        off = self.offset[i] + self.wander[i][..., None] * np.sin(t[..., None] / 400.0 + 2 * self.phase[i])
        for j, tj, d in self.jumps:
            off[j] = off[j] + np.where(t[j][..., None] >= tj, d, 0.0)
        return self.ephemeris(t) + off


def corrupt(snr: np.ndarray, rng, rate: float) -> np.ndarray:
    """Now and then a NaN, zero, negative or infinite SNR in place of a measured one."""
    bad = rng.uniform(size=snr.shape) < rate
    return np.where(bad, rng.choice([math.nan, 0.0, -3.0, math.inf], size=snr.shape), snr)


SETTLE_S = 0.3


def servo_times(t0, start_xy, points_xy, back_xy, rate_deg_s):
    """Dwell mid-times (n, m) of dwells at points_xy (n, m, 2) reached one after another from start_xy
    (n, 2) from t0, each move its larger axis' travel at rate_deg_s plus settling; and the mid-time
    (n,) of a dwell at back_xy (n, 2) after them (the aim)."""
    t, at, out = np.asarray(t0, dtype=float), start_xy, []
    for j in range(points_xy.shape[1]):
        t = t + SETTLE_S + np.max(np.abs(points_xy[:, j] - at), axis=-1) / rate_deg_s + DWELL_S / 2
        out.append(t)
        t, at = t + DWELL_S / 2, points_xy[:, j]
    t_back = t + SETTLE_S + np.max(np.abs(back_xy - at), axis=-1) / rate_deg_s + DWELL_S / 2
    return np.stack(out, axis=1), t_back


def run_lockstep(kwargs: dict, n: int, steps: int, seed: int, rate_deg_s: float | None = None) -> dict:
    """n scalar trackers and one batch of n through the same steps; asserts the same plans, aims and
    state at every step and returns how often each branch was taken.  rate_deg_s: the moves take
    their travel at this rate (a dish in servo timing), not a fixed time."""
    rng = np.random.default_rng(seed)
    sky = Sky(n, rng, steps)
    pols = [ConscanPolicy(**kwargs) for _ in range(n)]
    batch = ConscanBatch(n, **kwargs)
    start = sky.target(np.zeros(n)) + rng.normal(0, 0.3, (n, 2))
    rate = np.where(sky.has_eph[:, None], sky.rate, 0.0)
    batch.reset(start, np.zeros(n), rate)
    for i, p in enumerate(pols):
        p.reset(*start[i], 0.0, velocity=tuple(rate[i]))
    seen = dict.fromkeys(("skipped", "scanned", "reacquired", "jumped", "alarmed", "no_fit"), 0)
    prev: list[list[Dwell]] = [[] for _ in range(n)]
    prev_xy, prev_snr, prev_t, n_prev = np.zeros((n, 4, 2)), np.full((n, 4), np.nan), np.zeros((n, 4)), np.zeros(n, int)
    for k in range(steps):
        t0 = k * STEP_S
        if k == steps // 2:  # episodes that end: a third of the trackers start over
            which = np.arange(n) % 3 == 1
            again = sky.target(np.full(n, t0)) + rng.normal(0, 0.2, (n, 2))
            batch.reset(again, np.full(n, t0), rate, which=which)
            for i in np.flatnonzero(which):
                pols[i].reset(*again[i], t0, velocity=tuple(rate[i]))
        t_scan = np.full(n, t0 + 7.0)
        x, y, radius, n_scans = batch.scan_plan(t_scan)
        plans = [p.scan_plan(t0 + 7.0) for p in pols]
        np.testing.assert_allclose(np.column_stack([x, y, radius]),
                                   [(q.x_deg, q.y_deg, q.radius_deg) for q in plans], rtol=0, atol=TOL)
        assert list(n_scans) == [q.n_scans for q in plans]
        # The scans: dwells at the plan's points, a move and a dwell apart.
        uv = scan_offsets_uv(radius)
        sx, sy = coords.from_local_offsets(x[:, None], y[:, None], uv[..., 0], uv[..., 1])
        s_xy = np.stack([sx, sy], axis=-1) + rng.normal(0, 0.002, (n, 3, 2))  # encoder jitter
        s_t = t0 + (MOVE_S + DWELL_S) * np.arange(1, 4) - DWELL_S / 2 + np.zeros((n, 1))
        t_aim = t0 + (MOVE_S + DWELL_S) * n_scans + MOVE_S + DWELL_S / 2
        if rate_deg_s is not None:
            last = prev_xy[np.arange(n), np.maximum(n_prev - 1, 0)]
            origin = np.where((n_prev > 0)[:, None], last, np.column_stack([x, y]))
            servo_t, servo_aim = servo_times(t0, origin, s_xy, np.column_stack([x, y]), rate_deg_s)
            s_t = servo_t
            t_aim = np.where(n_scans > 0, servo_aim, t_aim)
        s_snr = corrupt(gain_at(s_xy, sky.target(s_t), rng), rng, 0.04)
        if k % 17 == 5:  # every dwell at one place: singular normal equations, no fit
            s_xy[::3] = s_xy[::3, :1]
            s_t[::3] = s_t[::3, :1]
        eph = np.where(sky.has_eph[:, None], sky.ephemeris(t_aim), np.nan)
        got = batch.aim(s_xy, s_snr, s_t, n_scans, t_aim, BW, prev_xy, prev_snr, prev_t, n_prev, eph)
        for i, p in enumerate(pols):
            scans = [Dwell(*s_xy[i, j], s_snr[i, j], 0.0, s_t[i, j]) for j in range(n_scans[i])]
            step = StepInput(scans, prev[i][-1] if prev[i] else None, float(t_aim[i]),
                             tuple(eph[i]) if sky.has_eph[i] else None, BW, tuple(prev[i]))
            np.testing.assert_allclose(got[i], p.aim(step), rtol=0, atol=TOL)
        seen["reacquired"] += batch.reacquired.sum()
        seen["jumped"] += batch.jumped.sum()
        seen["no_fit"] += ((n_scans > 0) & ~batch.fitted).sum()
        # The dwells on the estimate: the aim's, then the estimate's at each unscanned dwell.
        a_xy, a_t = [got], [t_aim]
        for j in range(1, 4):
            a_t.append(t_aim + (MOVE_S + DWELL_S) * j)
            at = batch.aim_at(a_t[-1])
            for i in np.flatnonzero(n_scans == 0):
                np.testing.assert_allclose(at[i], pols[i].aim_at(float(a_t[-1][i])), rtol=0, atol=TOL)
            a_xy.append(at)
        prev_xy, prev_t = np.stack(a_xy, axis=1), np.stack(a_t, axis=1)
        n_prev = 1 + (3 - n_scans)
        prev_snr = corrupt(gain_at(prev_xy, sky.target(prev_t), rng), rng, 0.02)
        prev_snr = np.where(np.arange(4) < n_prev[:, None], prev_snr, np.nan)
        batch.observe_aims(prev_snr, n_prev)
        for i, p in enumerate(pols):
            prev[i] = [Dwell(*prev_xy[i, j], prev_snr[i, j], 0.0, prev_t[i, j]) for j in range(n_prev[i])]
            p.observe_aims(tuple(prev[i]))
        seen["alarmed"] += batch.alarmed.sum()
        seen["skipped"] += (n_scans == 0).sum()
        seen["scanned"] += (n_scans > 0).sum()
        assert_same_state(batch, pols)
    truth = sky.target(t_aim)
    seen["lead_growth"] = batch.lead_growth.copy()
    seen["s_per_deg"] = seconds_per_degree(batch.move_sums)
    seen["median_error"] = float(np.median(coords.separation_deg(got[:, 0], got[:, 1], truth[:, 0], truth[:, 1])))
    return seen


def test_batch_steps_like_n_scalar_trackers_skipping_jumping_and_reacquiring():
    seen = run_lockstep({"scan_radius_deg": 1.0, "skip_factor": 1.0}, n=12, steps=220, seed=3)
    assert seen["skipped"] >= 50 and seen["scanned"] >= 1000, seen
    assert seen["reacquired"] >= 3 and seen["jumped"] >= 2 and seen["alarmed"] >= 5, seen
    assert seen["no_fit"] >= 5, seen  # scans that could not pin the centre down (bad SNR, singular)
    assert seen["median_error"] < 0.05, seen  # and they tracked: the comparison was not of lost trackers
    assert not seen["lead_growth"].any(), seen   # every move the same time: nothing learned of moving


def test_batch_matches_with_other_settings_no_skipping_no_reacquire_a_wider_beam():
    kwargs = {"scan_radius_deg": 1.2, "min_radius_deg": 0.5, "may_skip": False, "reacquire": False,
              "beamwidth_deg": 2.5, "aim_weight": 300.0, "jump_gate": 3.0}
    seen = run_lockstep(kwargs, n=8, steps=200, seed=8)
    assert seen["skipped"] == 0 and seen["reacquired"] == 0 and seen["jumped"] >= 5, seen


def test_batch_matches_where_the_moves_take_their_travel_at_the_axes_rate():
    """A dish that slews (servo timing): both learn how long it takes to move, and price a wider scan's
    longer lead alike."""
    seen = run_lockstep({"scan_radius_deg": 1.0, "skip_factor": 1.0}, n=8, steps=160, seed=6, rate_deg_s=1.0)
    assert seen["scanned"] >= 600 and seen["skipped"] >= 10, seen
    # It learned the dish's 1 s per degree, and the lead grows by (1 + 1/sqrt 3) chords of travel per
    # degree of radius: a chord is 1.2-1.7 radii of larger-axis travel near X = 0, more far from it,
    # where a step on the sky in Y is a longer one for the Y axis.
    np.testing.assert_allclose(seen["s_per_deg"], 1.0, rtol=1e-9)
    assert np.all(seen["lead_growth"] > 1.577 * 1.2), seen["lead_growth"]


def test_batch_matches_counting_the_receivers_noise():
    # 64 samples a dwell at 30 dB: the estimator's 2 / (N SNR) is a seventh of the measuring factor's
    # variance on the peak, more at the scan points, so every branch that uses the noise sees it.
    seen = run_lockstep({"scan_radius_deg": 1.0, "skip_factor": 1.0, "samples_per_dwell": 64}, n=8, steps=200, seed=4)
    assert seen["scanned"] >= 800 and seen["skipped"] >= 20 and seen["alarmed"] >= 2, seen


def test_the_receivers_noise_is_added_at_the_level_of_the_dwells():
    plain, counted = ConscanPolicy(), ConscanPolicy(samples_per_dwell=2048)
    sd = plain.ln_noise_sd
    assert counted.ln_variance(None) == plain.ln_variance(math.log(15.8)) == sd**2  # no level, or not counted
    # 12 dB on the peak: 2 / (2048 x 15.8) beside the factor's 0.0148^2; 6 dB lower, four times that.
    assert counted.ln_variance(math.log(15.8)) == pytest.approx(sd**2 + 2 / (2048 * 15.8))
    assert counted.ln_variance(math.log(15.8 / 4)) == pytest.approx(sd**2 + 8 / (2048 * 15.8))
    batch = ConscanBatch(1, samples_per_dwell=2048)
    np.testing.assert_allclose(batch.ln_variance(np.array([math.log(15.8), math.nan])),
                               [counted.ln_variance(math.log(15.8)), sd**2])


class OneTracker:
    """ConscanBatch(1) behind the scalar Policy interface: what a live `rl` on conscan would run."""

    def __init__(self, **kwargs):
        self.batch = ConscanBatch(1, **kwargs)

    def reset(self, x, y, t, velocity=(0.0, 0.0)):
        self.batch.reset(np.array([[x, y]]), np.array([t]), np.array([velocity]))

    def scan_plan(self, t_scan):
        x, y, r, n = self.batch.scan_plan(np.array([t_scan]))
        return ScanPlan(float(x[0]), float(y[0]), float(r[0]), n_scans=int(n[0]))

    def aim(self, step):
        return tuple(float(v) for v in self.batch.aim_step(step)[0])

    def aim_at(self, t):
        return tuple(float(v) for v in self.batch.aim_at(np.array([t]))[0])

    def observe_aims(self, dwells):
        self.batch.observe_aims_step(dwells)


@pytest.mark.parametrize("ephemeris", [True, False])
def test_one_tracker_on_live_steps_is_conscanpolicy(ephemeris):
    """The n = 1 form on StepInput objects, with the scalar protocol's own inputs: no previous aim at
    the first step, one or four dwells on the estimate after, a 0.3 deg jump at step 180 (mid-step)."""
    rng = np.random.default_rng(5)
    eph = lambda t: (40.0, 30.0 + 0.002 * t / 14.0)  # noqa: E731
    target = lambda t: (eph(t)[0] + (0.3 if t >= 14.0 * 180 + 11.5 else 0.0), eph(t)[1])  # noqa: E731
    kwargs = {"scan_radius_deg": 1.0, "max_skips": 10**6, "skip_factor": 1.0}
    ref, one = ConscanPolicy(**kwargs), OneTracker(**kwargs)
    velocity = (0.0, 0.002 / 14.0) if ephemeris else (0.0, 0.0)
    for p in (ref, one):
        p.reset(40.0, 30.0, 0.0, velocity=velocity)

    def dwell(x, y, t):
        g = beam.gain(coords.separation_deg(x, y, *target(t)), BW) * rng.uniform(0.95, 1.0)
        return Dwell(x, y, g * 1000.0, 10 * math.log10(g * 1000.0), t)

    prev, counts, alarms = [], [], 0
    for k in range(260):
        t = k * STEP_S
        plan, got_plan = ref.scan_plan(t + 7.0), one.scan_plan(t + 7.0)
        assert got_plan.n_scans == plan.n_scans
        assert (got_plan.x_deg, got_plan.y_deg, got_plan.radius_deg) == pytest.approx(
            (plan.x_deg, plan.y_deg, plan.radius_deg), abs=TOL)
        uv = scan_offsets_uv(plan.radius_deg)[:plan.n_scans]
        xs, ys = coords.from_local_offsets(plan.x_deg, plan.y_deg, uv[:, 0], uv[:, 1])
        scans = []
        for x, y in zip(np.atleast_1d(xs), np.atleast_1d(ys)):
            t += MOVE_S + DWELL_S
            scans.append(dwell(float(x), float(y), t - DWELL_S / 2))
        t_aim = t + MOVE_S + DWELL_S / 2
        step = StepInput(scans, prev[-1] if prev else None, t_aim, eph(t_aim) if ephemeris else None, BW, tuple(prev))
        want = ref.aim(step)
        assert one.aim(step) == pytest.approx(want, abs=TOL)
        t += MOVE_S + DWELL_S
        prev = [dwell(*want, t_aim)]
        for _ in range(3 - len(scans)):
            x, y = ref.aim_at(t + MOVE_S + DWELL_S / 2)
            assert one.aim_at(t + MOVE_S + DWELL_S / 2) == pytest.approx((x, y), abs=TOL)
            t += MOVE_S + DWELL_S
            prev.append(dwell(x, y, t - DWELL_S / 2))
        ref.observe_aims(tuple(prev))
        one.observe_aims(tuple(prev))
        alarms += int(one.batch.alarmed[0])
        counts.append(len(scans))
        assert_same_state(one.batch, [ref])
    if ephemeris:
        assert counts.count(0) >= 20 and alarms >= 1  # it skipped, and the jump tripped the level watch
    else:
        assert counts.count(0) == 0  # no ephemeris, no skipping


def test_trackers_that_did_not_scan_or_saw_nothing_are_left_as_they_were():
    """No scan this step, or only unusable levels: no fit, no adaptation; the aim is the prediction."""
    batch = ConscanBatch(3)
    batch.reset(np.array([[10.0, 20.0]] * 3), np.zeros(3), np.array([[1e-3, 0.0]] * 3))
    before = {k: np.copy(getattr(batch, k)) for k in ("s", "P", "q", "above", "lead_s", "peak_ln")}
    pts = np.full((3, 3, 2), np.nan)
    pts[2] = [[10.5, 20.0], [9.6, 20.3], [9.6, 19.7]]
    snr = np.array([[np.nan] * 3, [np.nan] * 3, [0.0, -1.0, np.nan]])
    t = np.array([[3.0, 6.5, 10.0]] * 3)
    # The last step's dwells on the estimate, spread and bright enough for a fit of their own: only
    # a step with scans fits them, as in ConscanPolicy.aim.
    prev_xy = np.array([[[10.4, 20.0], [9.7, 20.3], [9.7, 19.7], [10.0, 20.0]]] * 3)
    prev_snr = np.array([[900.0, 700.0, 650.0, 800.0]] * 3)
    prev_snr[2] = np.nan
    prev_t = np.array([[-3.0, -2.0, -1.0, -0.5]] * 3)
    got = batch.aim(pts, snr, t, np.array([0, 0, 3]), np.array([2.5, 2.5, 13.0]), BW,
                    prev_xy, prev_snr, prev_t, np.array([4, 3, 4]))
    assert not batch.fitted.any()
    for k in ("s", "P", "q", "above", "peak_ln"):
        np.testing.assert_array_equal(getattr(batch, k), before[k])
    np.testing.assert_array_equal(batch.lead_s[:2], before["lead_s"][:2])
    assert batch.lead_s[2] == pytest.approx(13.0 - 6.5)  # a scan was made: the lead is measured anyway
    np.testing.assert_allclose(got, [[10.0025, 20.0], [10.0025, 20.0], [10.013, 20.0]], atol=1e-12)
    batch.observe_aims(np.array([[np.nan, 0.0], [-1.0, np.inf], [np.nan, np.nan]]))
    np.testing.assert_array_equal(batch.peak_ln, before["peak_ln"])  # nothing usable: nothing seen


def test_an_ephemeris_sample_at_or_before_the_last_keeps_its_rate():
    """_fold_ephemeris learns a rate only from a later sample; the same time or an earlier one (a
    clock stepping back) moves the model's sample but keeps its rate, in the batch as in the scalar."""
    pols = [ConscanPolicy() for _ in range(3)]
    batch = ConscanBatch(3)
    batch.reset(np.array([[10.0, 20.0]] * 3), np.zeros(3), np.array([[1e-3, 0.0]] * 3))
    for p in pols:
        p.reset(10.0, 20.0, 0.0, velocity=(1e-3, 0.0))
    none = np.zeros((3, 0, 2))
    for t_aim in ([10.0, 10.0, 10.0], [20.0, 10.0, 5.0]):
        eph = np.array([[10.01, 20.001]] * 3) + np.asarray(t_aim)[:, None] * 2e-3
        got = batch.aim(none, none[..., 0], none[..., 0], np.zeros(3, int), np.array(t_aim), BW, ephemeris_xy=eph)
        for i, p in enumerate(pols):
            want = p.aim(StepInput((), None, t_aim[i], tuple(eph[i]), BW))
            np.testing.assert_allclose(got[i], want, rtol=0, atol=TOL)
        assert_same_state(batch, pols)
    assert batch.eph_v[0] == pytest.approx([2e-3, 2e-3]) and np.array_equal(batch.eph_v[1:], [[1e-3, 0.0]] * 2)
