"""Unit tests of sim_svc.world.World: determinism, the sim clock, the dwell SNR on axis,
the pointing-model offset, and stopping a paced slew."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sdr_svc.estimator import estimate_snr
from shared.physics import beam
from shared.scenario import load_scenario, replace_sim
from sim_svc.world import World

ROOT = Path(__file__).resolve().parents[1]
RATE = 0.1  # Table 4 servo rate, both axes


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(ROOT / "scenarios" / "paper-m33.toml")


def script(w: World) -> list:
    """A fixed sequence of hardware calls; returns everything the world answered."""
    out = []
    for x, y in [(0.5, 0.2), (1.0, -0.3), (1.2, 0.4), (8.0, 3.0)]:
        out.append(w.goto(x, y, RATE, RATE))
        block = w.iq(1.0)
        out.append((block.t_start, block.t_end, block.carrier_bin, block.iq.tobytes()))
        out.append(w.truth(w.t))
    out.append(w.read())
    return out


def park_until(w: World, t: float) -> None:
    """Let sim time pass to t without moving (a long dwell, as the agent parks)."""
    w.iq(t - w.t)


def aim_at_target(w: World, lead_s: float) -> None:
    """Point the dish where the target will be lead_s after the move ends: a long slew first
    if it is far (aimed where the target will be on arrival), then a small move onto it."""
    for _ in range(4):
        tx, ty = w.target.xy_at(w.t)
        duration = w.timing.move_duration(w.true_axes, (tx, ty), w.timing.servo_rates)
        tx, ty = w.target.xy_at(w.t + duration + lead_s)
        w.goto(tx, ty, RATE, RATE)
        if duration <= w.cfg.moving_period_s / w.cfg.moves_per_step:
            return
    raise AssertionError("the dish did not get onto the target")


# =============================================================== determinism

def test_same_seed_gives_identical_answers(scenario):
    a = script(World(scenario, seed=123))
    b = script(World(scenario, seed=123))
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x == y


def test_seed_defaults_to_the_scenarios(scenario):
    assert World(scenario).seed == scenario.seed == 1
    assert script(World(scenario)) == script(World(scenario, seed=1))


def test_different_seeds_differ(scenario):
    a = script(World(scenario, seed=123))
    b = script(World(scenario, seed=124))
    poses_a = [(p.axis1_enc_deg, p.axis2_enc_deg) for p in a[0::3]]
    poses_b = [(p.axis1_enc_deg, p.axis2_enc_deg) for p in b[0::3]]
    assert poses_a != poses_b
    assert all(ia[3] != ib[3] for ia, ib in zip(a[1::3], b[1::3]))   # IQ bytes
    assert [t.beam_x_deg for t in a[2::3]] != [t.beam_x_deg for t in b[2::3]]


def test_reload_restarts_the_world(scenario):
    w = World(scenario, seed=5)
    first = script(w)
    w.load(scenario, seed=5)
    assert w.t == scenario.t_start and w.moves == 0 and w.dwells == 0
    assert script(w) == first


# =============================================================== the sim clock

def test_world_starts_at_the_scenario_start_at_stow(scenario):
    w = World(scenario)
    assert w.t == scenario.t_start
    np.testing.assert_array_equal(w.true_axes, [0.0, 0.0])
    pose = w.read()
    assert abs(pose.axis1_enc_deg) <= 0.001 and abs(pose.axis2_enc_deg) <= 0.001  # encoder error only


def test_paper_timing_small_move_takes_2_5_s_and_dwell_1_s(scenario):
    w = World(scenario)
    for x, y in [(0.5, 0.5), (1.5, 0.5), (1.5, -0.5), (1.0, -1.0)]:
        t0 = w.t
        pose = w.goto(x, y, RATE, RATE)
        assert w.t - t0 == pytest.approx(2.5)
        assert pose.t == w.t and pose.t_start == t0 and not pose.stopped and not pose.moving
        assert pose.axis1_enc_deg == pytest.approx(x, abs=0.012) and pose.axis2_enc_deg == pytest.approx(y, abs=0.012)
        t0 = w.t
        block = w.iq(1.0)
        assert w.t - t0 == pytest.approx(1.0)
        assert (block.t_start, block.t_end) == (t0, w.t)
    assert (w.moves, w.dwells) == (4, 4)


def test_70_deg_slew_takes_700_s(scenario):
    w = World(scenario)
    t0 = w.t
    pose = w.goto(70.0, 0.0, RATE, RATE)
    # 70 deg at 0.1 deg/s; the controller error (0.01 deg) moves the goal by up to 0.1 s.
    assert w.t - t0 == pytest.approx(700.0, abs=0.11)
    assert pose.axis1_enc_deg == pytest.approx(70.0, abs=0.012)


def test_slew_rate_is_limited_by_the_servo(scenario):
    w = World(scenario)
    t0 = w.t
    w.goto(0.0, -70.0, 5.0, 5.0)  # asks for 5 deg/s, the Table 4 servo does 0.1
    assert w.t - t0 == pytest.approx(700.0, abs=0.11)
    w2 = World(scenario)
    t0 = w2.t
    w2.goto(20.0, 0.0, 0.05, 0.05)  # a slower request is honoured
    assert w2.t - t0 == pytest.approx(400.0, abs=0.3)


def test_true_pose_during_a_slew_is_interpolated(scenario):
    w = World(scenario)
    t0 = w.t
    w.goto(40.0, 0.0, RATE, RATE)
    mid = w.true_pose_at(t0 + 200.0)
    assert mid[0] == pytest.approx(20.0, abs=0.02)
    np.testing.assert_allclose(w.true_pose_at(w.t + 100.0), w.true_axes)


# =============================================================== signal

def test_on_axis_dwell_snr_is_the_peak_snr_less_the_measuring_factor(scenario):
    w = World(scenario, seed=11)
    park_until(w, scenario.t_start + 3.0 * 3600.0)  # M33 is well up by 23:00 UTC+7
    snrs = []
    for _ in range(60):
        aim_at_target(w, lead_s=0.5)
        block = w.iq(1.0)
        truth = w.truth(0.5 * (block.t_start + block.t_end))
        assert truth.target_el_deg > 20.0
        assert truth.error_deg < 0.03 and truth.gain > 0.999
        # The world's receiver noise has unit power: measure the carrier against it.
        snrs.append(estimate_snr(block.iq, block.carrier_bin, noise_floor=1.0).snr_db)
    snrs = np.array(snrs)
    peak = scenario.config.receiver.peak_snr_db
    assert peak == 30.0
    tol = 0.02  # the carrier estimate at 30 dB over 2048 samples: ~0.004 dB sd
    assert np.all(snrs <= peak + tol)
    assert np.all(snrs >= peak - 0.25 - tol)
    # U(0.95, 1) on average costs 0.11 dB, and it really varies dwell to dwell
    assert np.mean(snrs) == pytest.approx(peak + 10 * np.log10(0.975), abs=0.05)
    assert np.ptp(snrs) > 0.1


def test_receiver_noise_has_unit_power(scenario):
    w = World(scenario, seed=12)
    floors = [estimate_snr(w.iq(1.0).iq, 256).noise_power for _ in range(50)]
    assert np.mean(floors) == pytest.approx(1.0, rel=0.01)


def test_dwell_off_the_target_sees_no_carrier(scenario):
    w = World(scenario, seed=13)
    block = w.iq(1.0)  # at stow, M33 is below the horizon: 100 deg away
    assert w.truth(block.t_end).gain < 1e-6
    assert estimate_snr(block.iq, block.carrier_bin).snr_db < 0.0


def test_iq_block_shape(scenario):
    block = World(scenario).iq(1.0)
    rx = scenario.config.receiver
    assert block.iq.dtype == np.complex64 and block.iq.shape == (rx.samples_per_dwell,)
    assert block.carrier_bin == rx.carrier_bin and block.sample_rate_hz == rx.sample_rate_hz


# =============================================================== pointing model

def test_pointing_model_offset_shows_in_the_truth(scenario):
    w = World(replace_sim(scenario, pointing_model_x_deg=0.5), seed=3)
    park_until(w, scenario.t_start + 3.0 * 3600.0)
    for _ in range(5):
        aim_at_target(w, lead_s=0.0)
        truth = w.truth(w.t)
        assert truth.error_deg == pytest.approx(0.5, abs=0.03)
        assert truth.beam_x_deg == pytest.approx(truth.target_x_deg + 0.5, abs=0.03)
        assert truth.gain == pytest.approx(beam.gain(0.5, 2.0), abs=0.01)


def test_no_pointing_model_offset_points_on_target(scenario):
    # the control for the test above: the same aiming without the offset is on target
    w = World(scenario, seed=3)
    park_until(w, scenario.t_start + 3.0 * 3600.0)
    for _ in range(5):
        aim_at_target(w, lead_s=0.0)
        assert w.truth(w.t).error_deg < 0.03


# =============================================================== paced motion and stop

def test_stop_from_another_thread_cuts_a_paced_slew_short(scenario):
    w = World(replace_sim(scenario, speed=10.0))  # a 700 s slew would take 70 s of wall time
    assert w.speed == 10.0
    t0 = w.t
    result = {}
    mover = threading.Thread(target=lambda: result.setdefault("pose", w.goto(70.0, 0.0, RATE, RATE)),
                             daemon=True)
    wall0 = time.monotonic()
    mover.start()
    # goto clears any earlier stop when it starts, so keep asking until it has returned.
    while mover.is_alive() and time.monotonic() - wall0 < 5.0:
        w.stop()
        mover.join(0.01)
    assert not mover.is_alive(), "stop() did not end the paced slew"
    pose = result["pose"]
    advanced = w.t - t0
    assert pose.stopped
    assert 0.0 <= advanced < 100.0  # far less than the 700 s of the full slew
    # the axes stopped where the slew had got to, at 0.1 deg/s
    assert w.true_axes[0] == pytest.approx(RATE * advanced, abs=0.01)
    assert pose.axis1_enc_deg < 10.0


def test_paced_move_that_is_not_stopped_runs_to_the_end(scenario):
    w = World(scenario, speed=1000.0)  # a 2.5 s move takes 2.5 ms of wall time
    t0 = w.t
    pose = w.goto(0.5, 0.5, RATE, RATE)
    assert not pose.stopped
    assert w.t - t0 == pytest.approx(2.5)


def test_stop_while_idle_does_not_shorten_the_next_dwell(scenario):
    w = World(scenario, speed=1000.0)  # a 1 s dwell takes 1 ms of wall time
    w.stop()  # e.g. an operator's mount stop between moves
    t0 = w.t
    block = w.iq(1.0)
    assert w.t - t0 == pytest.approx(1.0)
    assert block.t_end - block.t_start == pytest.approx(1.0)


def test_a_goto_with_drift_moves_on_after_arriving_until_the_next_motion_or_a_stop(scenario):
    w = World(scenario, seed=3)
    w.goto(0.5, 0.2, RATE, RATE)
    w.iq(1.0)
    at_rest = w.true_pose_at(w.t)
    arrived = w.goto(1.0, 0.5, RATE, RATE, drift=(0.2, -0.1))
    t_arrived = w.t
    w.iq(2.0)  # a dwell on the move: the axes have gone on 0.4 and -0.2 deg
    moved = w.true_pose_at(w.t) - w.true_pose_at(t_arrived)
    assert moved == pytest.approx([0.4, -0.2], abs=1e-9)
    read = w.read()
    assert (read.axis1_enc_deg - arrived.axis1_enc_deg, read.axis2_enc_deg - arrived.axis2_enc_deg) == \
        pytest.approx((0.4, -0.2), abs=1e-9)
    w.stop()  # a stop ends the drift where it has got to
    held = w.true_pose_at(w.t)
    w.iq(5.0)
    assert w.true_pose_at(w.t) == pytest.approx(held, abs=1e-12)
    assert not np.allclose(held, at_rest)
    # The next motion starts where the drift left the axes, and a goto without drift stays put.
    w.goto(1.5, 0.5, RATE, RATE)
    t1 = w.t
    w.iq(3.0)
    assert w.true_pose_at(w.t) == pytest.approx(w.true_pose_at(t1), abs=1e-12)


def test_the_hardware_stops_at_its_limit_switches_beyond_the_soft_limits(scenario):
    # The mount never sends the dish past its soft limits (+-85 deg here); the hardware link can be
    # asked anything (before, sim/hw/mount/goto took axis 2 to 89 deg): it stops at the switch, 2 deg on.
    from sim_svc.world import HARD_MARGIN_DEG

    w = World(scenario, seed=3)
    pose = w.goto(10.0, 89.0, 5.0, 5.0)
    assert pose.stopped and w.true_axes[1] == pytest.approx(85.0 + HARD_MARGIN_DEG)
    assert w.true_axes[0] == pytest.approx(10.0, abs=0.05)
    w.goto(10.0, 80.0, 5.0, 5.0, drift=(0.0, 1.0))  # and a drift runs into it as well
    w.iq(30.0)
    assert w.true_pose_at(w.t)[1] == pytest.approx(85.0 + HARD_MARGIN_DEG)
    assert not w.goto(10.0, 84.0, 5.0, 5.0).stopped  # within the limits, as ever


def test_a_dwell_on_the_move_keeps_more_of_a_moving_targets_signal():
    # The ISS-class pass of leo-xy.toml at culmination, 0.9 deg/s, without its pointing-model error:
    # a dish that arrives on the target and holds loses it across a 1 s dwell; one that follows keeps it.
    sc = replace_sim(load_scenario(ROOT / "scenarios" / "leo-xy.toml"), pointing_model_x_deg=0.0,
                     pointing_model_y_deg=0.0)
    kept = []
    for follow in (False, True):
        w = World(sc, seed=2)
        park_until(w, sc.t_start + 318.0)
        w.goto(*w.target.xy_at(w.t + 10.0), 5.0, 5.0)  # near the target first (a slew)
        t_arrive = w.t + sc.config.sim.moving_period_s / sc.config.sim.moves_per_step  # a paper move
        x0, y0 = w.target.xy_at(t_arrive)
        x1, y1 = w.target.xy_at(t_arrive + 1.0)
        w.goto(x0, y0, 5.0, 5.0, drift=(x1 - x0, y1 - y0) if follow else None)
        assert w.t == pytest.approx(t_arrive)
        t0 = w.t
        w.iq(1.0)
        kept.append(np.mean([w.gain_at(t) for t in np.linspace(t0, w.t, 21)]))
    assert kept[1] > 0.99 and kept[0] < kept[1] - 0.02, kept
