"""How long the dish takes to move, learned from its dwells (agent_svc/policies/move_time.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent_svc.policies.move_time import (LEAD_CHORDS, fold_moves, fresh_sums, lead_per_radius,
                                          seconds_per_degree, travel_deg)
from shared.physics import coords
from shared.physics.observation import scan_offsets_uv

DWELL_S, SETTLE_S = 3.5, 0.5


def scan_points(n, radius, rng, x_range=10.0):
    centre = rng.uniform(-x_range, x_range, (n, 2))
    uv = scan_offsets_uv(np.full(n, radius))
    x, y = coords.from_local_offsets(centre[:, None, 0], centre[:, None, 1], uv[..., 0], uv[..., 1])
    return np.stack([x, y], axis=-1)


def dwell_times(xy, s_per_deg):
    """Mid-times of dwells at xy (n, m, 2) one after another: a dwell, settling and the larger axis'
    travel at s_per_deg (n,) between each; s_per_deg 0: every move the same 2.5 s (paper timing)."""
    moves = np.where(s_per_deg[:, None] > 0, SETTLE_S + travel_deg(xy[:, :-1], xy[:, 1:]) * s_per_deg[:, None], 2.5)
    gaps = DWELL_S + moves
    start = 1.755e9 + np.zeros((len(xy), 1))   # a unix time, as the sessions' clocks are
    return np.concatenate([start, start + np.cumsum(gaps, axis=1)], axis=1)


def learn(steps, s_per_deg, rng, radii=(0.3, 0.6), sums=None):
    n = len(s_per_deg)
    sums = fresh_sums(n) if sums is None else sums
    for _ in range(steps):
        xy = scan_points(n, rng.uniform(*radii), rng)
        sums = fold_moves(sums, xy, dwell_times(xy, s_per_deg), np.ones(xy.shape[:2], dtype=bool))
    return sums


def test_it_learns_the_dishs_seconds_per_degree_and_nothing_in_the_papers_timing(rng=np.random.default_rng(1)):
    rates = np.array([0.1, 0.3, 2.0])                  # deg/s
    sums = learn(12, np.concatenate([1 / rates, [0.0]]), rng)
    np.testing.assert_allclose(seconds_per_degree(sums)[:3], 1 / rates, rtol=1e-6)
    # Every move the same time, at a unix-time clock: the slope is exactly nothing, not float noise.
    assert seconds_per_degree(sums)[3] == 0.0


def test_the_lead_grows_by_the_travel_between_the_scans_and_back():
    rng = np.random.default_rng(2)
    sums = learn(10, np.array([10.0, 0.0]), rng)     # 0.1 deg/s, and paper timing
    xy = scan_points(2, 0.5, rng, x_range=0.0)         # near X = 0: axes and sky agree
    growth = lead_per_radius(sums, xy, np.array([0.5, 0.5]))
    chord = travel_deg(xy[:, :-1], xy[:, 1:]).mean(axis=1)
    assert growth[0] == pytest.approx(10.0 * LEAD_CHORDS * chord[0] / 0.5)
    # A chord is sqrt 3 radii on the sky, 0.71-1 of that on the larger axis.
    assert 10.0 * LEAD_CHORDS * math.sqrt(3) * 0.7 < growth[0] < 10.0 * LEAD_CHORDS * math.sqrt(3) + 1e-9
    assert growth[1] == 0.0


def test_a_new_dish_speed_is_taken_up_and_old_moves_forgotten():
    rng = np.random.default_rng(3)
    sums = learn(20, np.array([10.0]), rng)
    sums = learn(40, np.array([2.0]), rng, sums=sums)
    assert seconds_per_degree(sums)[0] == pytest.approx(2.0, rel=0.1)   # 40 scan steps on
    sums = learn(40, np.array([2.0]), rng, sums=sums)
    assert seconds_per_degree(sums)[0] == pytest.approx(2.0, rel=0.01)


def test_moves_that_say_nothing_leave_the_fit_alone():
    rng = np.random.default_rng(4)
    sums = learn(5, np.array([10.0, 10.0, 10.0]), rng)
    xy = scan_points(3, 0.4, rng)
    t = dwell_times(xy, np.full(3, 10.0))
    t[0, 2] = math.nan                                 # a dwell without a time
    t[1] = t[1, 0]                                     # dwells at one instant
    made = np.ones(xy.shape[:2], dtype=bool)
    made[2] = False                                    # no scan this step
    after = fold_moves(sums, xy, t, made)
    np.testing.assert_array_equal(after[1:], sums[1:])  # kept, not even forgotten
    assert after[0, 0] == pytest.approx(0.9 * sums[0, 0] + 1)  # one of the two moves was usable


def test_too_few_or_too_alike_moves_give_no_slope():
    assert seconds_per_degree(fresh_sums(2)).tolist() == [0.0, 0.0]
    xy = np.array([[[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]])  # two moves of the same travel
    sums = fold_moves(fresh_sums(1), xy, dwell_times(xy, np.array([10.0])), np.ones((1, 3), dtype=bool))
    assert seconds_per_degree(sums)[0] == 0.0
