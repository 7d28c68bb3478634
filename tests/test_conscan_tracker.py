"""The conscan tracker (agent_svc/policies/conscan.py), n dishes at once, driven through the
allocating protocol (scan_plan -> scans -> aim -> aim_at for the unscanned dwells -> observe_aims)
with a synthetic Gaussian beam and the paper's measuring factor: every branch is taken, the
trackers track, and the live policy is the n = 1 view of the same batch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent_svc.policies.base import Dwell, StepInput
from agent_svc.policies.conscan import ConscanBatch, ConscanPolicy, ConscanSettings
from agent_svc.policies.move_time import seconds_per_degree
from shared.physics import beam, coords
from shared.physics.observation import scan_offsets_uv

BW = 2.0
MOVE_S, DWELL_S = 2.5, 1.0     # a step: four moves and four dwells, 14 s
STEP_S = 4 * (MOVE_S + DWELL_S)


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


def run_batch(settings: dict, n: int, steps: int, seed: int, rate_deg_s: float | None = None,
              level=None, burst_rate: float = 0.0) -> dict:
    """n trackers through the same sky; returns how often each branch was taken, what they learned
    of moving and how well they tracked.  rate_deg_s: the moves take their travel at this rate (a
    dish in servo timing), not a fixed time.  level: a function of time (s) scaling every SNR (a
    receiver's gain); burst_rate: the share of scan dwells ten times too bright (interference)."""
    rng = np.random.default_rng(seed)
    sky = Sky(n, rng, steps)
    batch = ConscanBatch(n, ConscanSettings(**settings))
    start = sky.target(np.zeros(n)) + rng.normal(0, 0.3, (n, 2))
    rate = np.where(sky.has_eph[:, None], sky.rate, 0.0)
    batch.reset(start, np.zeros(n), rate)
    seen = dict.fromkeys(("skipped", "scanned", "reacquired", "jumped", "alarmed", "no_fit", "bursts", "burst_hits"), 0)
    gain = (lambda t: 1.0) if level is None else level
    prev_xy, prev_snr, prev_t, n_prev = np.zeros((n, 4, 2)), np.full((n, 4), np.nan), np.zeros((n, 4)), np.zeros(n, int)
    for k in range(steps):
        t0 = k * STEP_S
        if k == steps // 2:  # episodes that end: a third of the trackers start over
            which = np.arange(n) % 3 == 1
            again = sky.target(np.full(n, t0)) + rng.normal(0, 0.2, (n, 2))
            kept = {name: np.copy(getattr(batch.kf, name)[~which]) for name in ("s", "P", "q")}
            batch.reset(again, np.full(n, t0), rate, which=which)
            for name, value in kept.items():  # the others go on as they were
                np.testing.assert_array_equal(getattr(batch.kf, name)[~which], value)
            assert np.isnan(batch.peak_ln[which]).all() and (batch.eph_samples[which] == 0).all()
        x, y, radius, n_scans = batch.scan_plan(np.full(n, t0 + 7.0))
        assert set(n_scans) <= {0, 3} and np.all((radius == 0) == (n_scans == 0))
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
        s_snr = corrupt(gain_at(s_xy, sky.target(s_t), rng) * gain(s_t), rng, 0.04 if level is None else 0.0)
        burst = (rng.uniform(size=s_snr.shape) < burst_rate) & (np.arange(3) < n_scans[:, None])
        s_snr = np.where(burst, 10.0 * s_snr, s_snr)
        if k % 17 == 5:  # every dwell at one place: singular normal equations, no fit
            s_xy[::3] = s_xy[::3, :1]
            s_t[::3] = s_t[::3, :1]
        eph = np.where(sky.has_eph[:, None], sky.ephemeris(t_aim), np.nan)
        got = batch.aim(s_xy, s_snr, s_t, n_scans, t_aim, BW, prev_xy, prev_snr, prev_t, n_prev, eph)
        assert np.isfinite(got).all()
        seen["bursts"] += (burst.any(axis=1) & sky.has_eph).sum()  # the gate is on an ephemeris' offset only
        seen["burst_hits"] += (burst.any(axis=1) & batch.bursts).sum()
        seen["reacquired"] += batch.reacquired.sum()
        seen["jumped"] += batch.jumped.sum()
        seen["no_fit"] += ((n_scans > 0) & ~batch.fitted).sum()
        # The dwells on the estimate: the aim's, then the estimate's at each unscanned dwell.
        a_xy, a_t = [got], [t_aim]
        for j in range(1, 4):
            a_t.append(t_aim + (MOVE_S + DWELL_S) * j)
            a_xy.append(batch.aim_at(a_t[-1]))
        prev_xy, prev_t = np.stack(a_xy, axis=1), np.stack(a_t, axis=1)
        n_prev = 1 + (3 - n_scans)
        prev_snr = corrupt(gain_at(prev_xy, sky.target(prev_t), rng) * gain(prev_t), rng, 0.02 if level is None else 0.0)
        prev_snr = np.where(np.arange(4) < n_prev[:, None], prev_snr, np.nan)
        batch.observe_aims(prev_snr, n_prev)
        seen["alarmed"] += batch.alarmed.sum()
        seen["skipped"] += (n_scans == 0).sum()
        seen["scanned"] += (n_scans > 0).sum()
        assert np.isfinite(batch.kf.s).all() and np.isfinite(batch.kf.P).all() and (batch.kf.q > 0).all()
    truth = sky.target(t_aim)
    seen["lead_growth"] = batch.lead_growth.copy()
    seen["s_per_deg"] = seconds_per_degree(batch.move_sums)
    seen["median_error"] = float(np.median(coords.separation_deg(got[:, 0], got[:, 1], truth[:, 0], truth[:, 1])))
    return seen


def test_the_trackers_skip_jump_reacquire_and_track():
    seen = run_batch({"scan_radius_deg": 1.0, "skip_factor": 1.0}, n=12, steps=220, seed=3)
    assert seen["skipped"] >= 50 and seen["scanned"] >= 1000, seen
    assert seen["reacquired"] >= 3 and seen["jumped"] >= 2 and seen["alarmed"] >= 5, seen
    assert seen["no_fit"] >= 5, seen  # scans that could not pin the centre down (bad SNR, singular)
    assert seen["median_error"] < 0.05, seen  # and they tracked through all of it
    assert not seen["lead_growth"].any(), seen   # every move the same time: nothing learned of moving


def test_a_level_trend_follows_a_drifting_gain():
    """A receiver gain cycling 0.5 dB every 30 min: with a trend (level_trend, off by default: see its
    comment) the level follows it; without, the level lags, the dwells on the estimate look too faint,
    and it alarms."""
    def cycle(t):
        return 10 ** (0.05 * np.sin(2 * np.pi * np.asarray(t) / 1800.0))

    following = run_batch({"scan_radius_deg": 1.0, "level_trend": 0.01, "level_memory": 0.1}, n=6, steps=200,
                          seed=5, level=cycle)
    lagging = run_batch({"scan_radius_deg": 1.0}, n=6, steps=200, seed=5, level=cycle)
    assert following["alarmed"] < 0.5 * lagging["alarmed"], (following, lagging)


def test_a_dwell_far_brighter_than_the_beam_allows_is_left_out():
    seen = run_batch({"scan_radius_deg": 1.0}, n=6, steps=200, seed=6, burst_rate=0.02)
    assert seen["bursts"] >= 30 and seen["burst_hits"] >= 0.8 * seen["bursts"], seen
    assert seen["median_error"] < 0.05, seen
    off = run_batch({"scan_radius_deg": 1.0, "burst_gate": 0.0}, n=6, steps=200, seed=6, burst_rate=0.02)
    assert off["burst_hits"] == 0


def test_other_settings_no_skipping_no_reacquire_a_wider_beam():
    settings = {"scan_radius_deg": 1.2, "min_radius_deg": 0.5, "may_skip": False, "reacquire": False,
                "beamwidth_deg": 2.5, "aim_weight": 300.0, "jump_gate": 3.0}
    seen = run_batch(settings, n=8, steps=200, seed=8)
    assert seen["skipped"] == 0 and seen["reacquired"] == 0 and seen["jumped"] >= 5, seen


def test_where_the_moves_take_their_travel_at_the_axes_rate_the_trackers_learn_it():
    """A dish that slews (servo timing): the trackers learn how long it takes to move, and price a
    wider scan's longer lead."""
    seen = run_batch({"scan_radius_deg": 1.0, "skip_factor": 1.0}, n=8, steps=160, seed=6, rate_deg_s=1.0)
    assert seen["scanned"] >= 600 and seen["skipped"] >= 10, seen
    # It learned the dish's 1 s per degree, and the lead grows by (1 + 1/sqrt 3) chords of travel per
    # degree of radius: a chord is 1.2-1.7 radii of larger-axis travel near X = 0, more far from it,
    # where a step on the sky in Y is a longer one for the Y axis.
    np.testing.assert_allclose(seen["s_per_deg"], 1.0, rtol=1e-9)
    assert np.all(seen["lead_growth"] > 1.577 * 1.2), seen["lead_growth"]


def test_counting_the_receivers_noise_every_branch_is_still_taken():
    # 64 samples a dwell at 30 dB: the estimator's 2 / (N SNR) is a seventh of the measuring factor's
    # variance on the peak, more at the scan points, so every branch that uses the noise sees it.
    seen = run_batch({"scan_radius_deg": 1.0, "skip_factor": 1.0, "samples_per_dwell": 64}, n=8, steps=200, seed=4)
    assert seen["scanned"] >= 800 and seen["skipped"] >= 20 and seen["alarmed"] >= 2, seen
    assert seen["median_error"] < 0.05, seen


def test_the_receivers_noise_is_added_at_the_level_of_the_dwells():
    plain, counted = ConscanSettings(), ConscanSettings(samples_per_dwell=2048)
    sd = plain.ln_noise_sd
    levels = np.array([math.nan, math.log(15.8), math.log(15.8 / 4)])
    assert list(plain.ln_variance(levels)) == [sd**2] * 3  # not counted
    # No level yet; 12 dB on the peak: 2 / (2048 x 15.8) beside the factor's 0.0148^2; 6 dB lower, four times that.
    np.testing.assert_allclose(counted.ln_variance(levels),
                               [sd**2, sd**2 + 2 / (2048 * 15.8), sd**2 + 8 / (2048 * 15.8)], rtol=1e-12)


def test_the_live_policy_is_one_row_of_the_batch():
    """ConscanPolicy on StepInput objects (no previous aim at the first step, one or four dwells on
    the estimate after, a 0.3 deg jump at step 180, mid-step) computes what row 0 of a batch of two
    computes from the same dwells as arrays, while row 1 tracks another source beside it."""
    rng = np.random.default_rng(5)
    eph = lambda t: (40.0, 30.0 + 0.002 * t / 14.0)  # noqa: E731
    target = lambda t: (eph(t)[0] + (0.3 if t >= 14.0 * 180 + 11.5 else 0.0), eph(t)[1])  # noqa: E731
    settings = {"scan_radius_deg": 1.0, "max_skips": 10**6, "skip_factor": 1.0}
    live, batch = ConscanPolicy(**settings), ConscanBatch(2, ConscanSettings(**settings))
    velocity = (0.0, 0.002 / 14.0)
    live.reset(40.0, 30.0, 0.0, velocity=velocity)
    batch.reset(np.array([[40.0, 30.0], [-10.0, 50.0]]), np.zeros(2), np.array([velocity, (1e-4, 0.0)]))

    def dwell(x, y, t):
        g = beam.gain(coords.separation_deg(x, y, *target(t)), BW) * rng.uniform(0.95, 1.0)
        return Dwell(x, y, g * 1000.0, 10 * math.log10(g * 1000.0), t)

    def rows(dwells, other, width):  # row 0: these dwells; row 1: the other source's, as arrays
        xy = np.full((2, width, 2), np.nan)
        xy[0, :len(dwells)] = np.reshape([(d.x_deg, d.y_deg) for d in dwells], (-1, 2))
        xy[1, :len(dwells)] = np.reshape(other, (-1, 2))
        snr = np.full((2, width), np.nan)
        snr[0, :len(dwells)] = [d.snr_linear for d in dwells]
        snr[1, :len(dwells)] = 900.0
        t = np.zeros((2, width))
        t[:, :len(dwells)] = [d.t for d in dwells]
        return xy, snr, t

    prev, counts, alarms = [], [], 0
    for k in range(260):
        t = k * STEP_S
        plan = live.scan_plan(t + 7.0)
        x, y, r, n = batch.scan_plan(np.full(2, t + 7.0))
        assert (plan.x_deg, plan.y_deg, plan.radius_deg, plan.n_scans) == (x[0], y[0], r[0], n[0])
        uv = scan_offsets_uv(plan.radius_deg)[:plan.n_scans]
        xs, ys = coords.from_local_offsets(plan.x_deg, plan.y_deg, uv[:, 0], uv[:, 1])
        scans = []
        for px, py in zip(np.atleast_1d(xs), np.atleast_1d(ys)):
            t += MOVE_S + DWELL_S
            scans.append(dwell(float(px), float(py), t - DWELL_S / 2))
        t_aim = t + MOVE_S + DWELL_S / 2
        step = StepInput(scans, prev[-1] if prev else None, t_aim, eph(t_aim), BW, tuple(prev))
        want = live.aim(step)
        other = np.column_stack([x[1] + 0.3 * np.ones(len(scans)), np.full(len(scans), y[1])])
        s_xy, s_snr, s_t = rows(scans, other, 3)
        p_xy, p_snr, p_t = rows(prev, [[-10.0, 50.0]] * len(prev), 4)
        got = batch.aim(s_xy, s_snr, s_t, np.array([len(scans), n[1]]), np.full(2, t_aim), BW,
                        p_xy, p_snr, p_t, np.array([len(prev)] * 2), np.array([eph(t_aim), (-10.0, 50.0)]))
        assert tuple(got[0]) == want
        t += MOVE_S + DWELL_S
        prev = [dwell(*want, t_aim)]
        for _ in range(3 - len(scans)):
            x, y = live.aim_at(t + MOVE_S + DWELL_S / 2)
            assert tuple(batch.aim_at(np.full(2, t + MOVE_S + DWELL_S / 2))[0]) == (x, y)
            t += MOVE_S + DWELL_S
            prev.append(dwell(x, y, t - DWELL_S / 2))
        live.observe_aims(tuple(prev))
        batch.observe_aims(rows(prev, [[0.0, 0.0]] * len(prev), 4)[1], np.array([len(prev)] * 2))
        assert live.estimate() == tuple(batch.estimate()[0])
        alarms += int(live.batch.alarmed[0])
        counts.append(len(scans))
    assert counts.count(0) >= 20 and alarms >= 1  # it skipped, and the jump tripped the level watch
    assert coords.separation_deg(*live.aim_at(t), *target(t)) < 0.05  # and it has the source after the jump


def test_trackers_that_did_not_scan_or_saw_nothing_are_left_as_they_were():
    """No scan this step, or only unusable levels: no fit, no adaptation; the aim is the prediction."""
    batch = ConscanBatch(3)
    batch.reset(np.array([[10.0, 20.0]] * 3), np.zeros(3), np.array([[1e-3, 0.0]] * 3))
    state = lambda: {"s": batch.kf.s, "P": batch.kf.P, "q": batch.kf.q, "above": batch.above,  # noqa: E731
                     "lead_s": batch.lead_s, "peak_ln": batch.peak_ln}
    before = {k: np.copy(v) for k, v in state().items()}
    pts = np.full((3, 3, 2), np.nan)
    pts[2] = [[10.5, 20.0], [9.6, 20.3], [9.6, 19.7]]
    snr = np.array([[np.nan] * 3, [np.nan] * 3, [0.0, -1.0, np.nan]])
    t = np.array([[3.0, 6.5, 10.0]] * 3)
    # The last step's dwells on the estimate, spread and bright enough for a fit of their own: only
    # a step with scans fits them.
    prev_xy = np.array([[[10.4, 20.0], [9.7, 20.3], [9.7, 19.7], [10.0, 20.0]]] * 3)
    prev_snr = np.array([[900.0, 700.0, 650.0, 800.0]] * 3)
    prev_snr[2] = np.nan
    prev_t = np.array([[-3.0, -2.0, -1.0, -0.5]] * 3)
    got = batch.aim(pts, snr, t, np.array([0, 0, 3]), np.array([2.5, 2.5, 13.0]), BW,
                    prev_xy, prev_snr, prev_t, np.array([4, 3, 4]))
    assert not batch.fitted.any()
    for k in ("s", "P", "q", "above", "peak_ln"):
        np.testing.assert_array_equal(state()[k], before[k])
    np.testing.assert_array_equal(batch.lead_s[:2], before["lead_s"][:2])
    assert batch.lead_s[2] == pytest.approx(13.0 - 6.5)  # a scan was made: the lead is measured anyway
    np.testing.assert_allclose(got, [[10.0025, 20.0], [10.0025, 20.0], [10.013, 20.0]], atol=1e-12)
    batch.observe_aims(np.array([[np.nan, 0.0], [-1.0, np.inf], [np.nan, np.nan]]))
    np.testing.assert_array_equal(batch.peak_ln, before["peak_ln"])  # nothing usable: nothing seen


def test_an_ephemeris_sample_at_or_before_the_last_keeps_its_rate():
    """A rate is learned only from a later sample; the same time or an earlier one (a clock stepping
    back) moves the model's sample but keeps its rate."""
    batch = ConscanBatch(3)
    batch.reset(np.array([[10.0, 20.0]] * 3), np.zeros(3), np.array([[1e-3, 0.0]] * 3))
    none = np.zeros((3, 0, 2))
    for first, t_aim in ((True, [10.0, 10.0, 10.0]), (False, [20.0, 10.0, 5.0])):
        eph = np.array([[10.01, 20.001]] * 3) + np.asarray(t_aim)[:, None] * 2e-3
        got = batch.aim(none, none[..., 0], none[..., 0], np.zeros(3, int), np.array(t_aim), BW, ephemeris_xy=eph)
        if first:  # the first sample: the offset takes it up, the estimate stays at the start's rate
            np.testing.assert_allclose(got, [[10.01, 20.0]] * 3, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(batch.eph_t, t_aim)
    assert batch.eph_v[0] == pytest.approx([2e-3, 2e-3]) and np.array_equal(batch.eph_v[1:], [[1e-3, 0.0]] * 2)
