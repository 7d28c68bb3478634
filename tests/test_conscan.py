"""conscan: an adaptive conical scan on the ephemeris offset (agent_svc/policies/conscan.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import scenario_file
from agent_svc.policies import ConscanPolicy, Dwell, StepInput, make_policy
from beamlock.inprocess import run_inprocess
from shared.physics import beam, coords
from shared.physics.observation import scan_offsets_uv
from shared.protocol.policies import CLASSICAL
from shared.scenario import load_scenario

SHORT_M33 = {"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:40:00+07:00"}


@pytest.fixture(scope="module")
def short_m33(tmp_path_factory):
    return load_scenario(scenario_file(tmp_path_factory.mktemp("conscan"), scenario=SHORT_M33))


def test_it_is_registered_with_the_scenarios_radius_as_its_widest():
    assert "conscan" in CLASSICAL
    p = make_policy("conscan", 1.0, snr_acc=0.95, beamwidth_deg=2.0)
    assert isinstance(p, ConscanPolicy) and p.max_scan_radius_deg == 1.0 and p.batch.settings.min_radius < 1.0


def test_it_keeps_more_signal_than_fit_at_a_comparable_error(short_m33):
    fit = run_inprocess(short_m33, "fit", 1)
    con = run_inprocess(short_m33, "conscan", 1)
    assert fit["efficiency"] == pytest.approx(0.625, abs=0.01)
    assert con["efficiency"] > 0.94
    assert con["mae_deg"] < max(1.6 * fit["mae_deg"], 0.015) and con["max_deg"] < 0.06
    radii = [s.scan_radius_deg for s in con["_result"].steps]
    assert radii[0] > 0.45 and max(radii[-50:]) < 0.35  # wide while unsure, then narrow


def test_it_is_deterministic_per_seed(short_m33):
    a = [s.error_deg for s in run_inprocess(short_m33, "conscan", 3)["_result"].steps]
    b = [s.error_deg for s in run_inprocess(short_m33, "conscan", 3)["_result"].steps]
    c = [s.error_deg for s in run_inprocess(short_m33, "conscan", 4)["_result"].steps]
    assert a == b and a != c


def test_a_pointing_model_error_is_acquired_wide_and_removed(tmp_path):
    path = scenario_file(tmp_path, scenario={"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:25:00+07:00"},
                         sim={"pointing_model_x_deg": 0.4})
    summary = run_inprocess(load_scenario(path), "conscan", 1)
    steps = summary["_result"].steps
    late = steps[len(steps) // 2:]
    assert steps[0].scan_radius_deg > 0.45 and max(s.scan_radius_deg for s in late) < 0.35
    # The ephemeris is 0.4 deg off where the beam points; the filter's offset takes it up.
    assert summary["mae_deg"] < 0.02 and max(s.error_deg for s in late) < 0.05


def _synthetic_steps(policy: ConscanPolicy, target, n: int, t0: float = 0.0, rng=None):
    """Drive the policy with a Gaussian beam and the paper's measuring factor, no simulator:
    target(t) -> (x, y).  Returns the scan radius and aim error of every step."""
    rng = rng or np.random.default_rng(0)
    bw, step_s, dwell_s = 2.0, 14.0, 2.0

    def dwell(x, y, t):
        tx, ty = target(t)
        g = beam.gain(coords.separation_deg(x, y, tx, ty), bw) * rng.uniform(0.95, 1.0)
        return Dwell(x, y, g * 1000.0, 10 * math.log10(g * 1000.0), t)

    out, prev, t = [], None, t0
    for _ in range(n):
        plan = policy.scan_plan(t + 3 * dwell_s)
        uv = scan_offsets_uv(plan.radius_deg)
        xs, ys = coords.from_local_offsets(plan.x_deg, plan.y_deg, uv[:, 0], uv[:, 1])
        scans = [dwell(float(x), float(y), t + (i + 0.5) * dwell_s * 1.5) for i, (x, y) in enumerate(zip(xs, ys))]
        t_aim = t + step_s - dwell_s / 2
        ax, ay = policy.aim(StepInput(scans, prev, t_aim, None, bw))
        prev = dwell(ax, ay, t_aim)
        out.append((plan.radius_deg, coords.separation_deg(ax, ay, *target(t_aim))))
        t += step_s
    return out


def test_it_widens_its_scan_when_the_target_jumps():
    """A target at rest that jumps 0.4 deg (a pointing-model error appearing): the radius, narrow
    before, opens up for the step after, and closes again once the filter has the target back.
    (The log-domain fit measures the jump even from the narrow scan, so one wide step is enough.)
    Without an ephemeris its process noise starts at a random walk's, so it takes about 200 steps of
    a source at rest to be sure enough for the narrow scan."""
    jump_t = 250 * 14.0
    target = lambda t: (40.0, 30.0 + (0.4 if t >= jump_t else 0.0))  # noqa: E731
    p = ConscanPolicy(scan_radius_deg=1.0)
    p.reset(40.0, 30.0, 0.0)
    steps = _synthetic_steps(p, target, 310)
    before, after, settled = steps[230:250], steps[251:254], steps[270:]
    assert max(e for _, e in steps[250:252]) > 0.1  # the jump shows in the aim error
    assert max(r for r, _ in after) > max(r for r, _ in before) + 0.1
    assert max(r for r, _ in settled) < 0.4 and max(e for _, e in settled) < 0.06


def test_a_manoeuvring_target_gets_a_wider_scan_than_a_quiet_one():
    """The radius follows the filter's uncertainty: a target on a random walk (the filter's
    process noise adapts up) is scanned wider than one at rest, which it tracks closely too."""
    rng = np.random.default_rng(2)
    v = np.zeros(2)
    path = {}
    for i in range(200 * 14):  # 1 s steps of an Ornstein-Uhlenbeck velocity, sigma 0.02 deg/s, tau 600 s
        v += -v / 600.0 + 0.02 * math.sqrt(2 / 600.0) * rng.standard_normal(2)
        path[i] = path.get(i - 1, np.array([40.0, 30.0])) + v
    walk = lambda t: tuple(path[min(int(t), len(path) - 1)])  # noqa: E731
    quiet = ConscanPolicy(scan_radius_deg=1.0)
    quiet.reset(40.0, 30.0, 0.0)
    moving = ConscanPolicy(scan_radius_deg=1.0)
    moving.reset(40.0, 30.0, 0.0)
    r_quiet = np.mean([r for r, _ in _synthetic_steps(quiet, lambda t: (40.0, 30.0), 200)[100:]])
    walked = _synthetic_steps(moving, walk, 200)[100:]
    assert np.mean([r for r, _ in walked]) > r_quiet + 0.1
    assert np.mean([e for _, e in walked]) < 0.08


def test_at_a_low_snr_counting_the_receivers_noise_nearly_halves_the_error(tmp_path, monkeypatch):
    """At 12 dB the estimator's 2 / (N SNR) is a fifth to a third of a dwell's log variance: a filter
    that leaves it out trusts its fits too much, reads the excess NIS as motion and follows the noise."""
    import beamlock.inprocess as inprocess
    from agent_svc.policies import policy_for

    path = scenario_file(tmp_path, "pointing-error.toml", receiver={"peak_snr_db": 12.0},
                         scenario={"start": "2025-08-22T00:00:00+07:00", "end": "2025-08-22T01:30:00+07:00"})
    scenario = load_scenario(path)
    assert policy_for("conscan", scenario).batch.settings.samples_per_dwell == scenario.config.receiver.samples_per_dwell
    counted = run_inprocess(scenario, "conscan", 1)
    monkeypatch.setattr(inprocess, "policy_for", lambda name, sc: make_policy(name, sc.agent.scan_radius_deg,
                                                                              sc.config.sim.snr_acc))
    alone = run_inprocess(scenario, "conscan", 1)
    assert counted["mae_deg"] < 0.7 * alone["mae_deg"], (counted["mae_deg"], alone["mae_deg"])
    assert counted["efficiency"] >= alone["efficiency"] - 0.005


def test_where_the_dish_slews_at_its_rates_it_scans_narrower_and_keeps_more(tmp_path, monkeypatch):
    """Servo timing: a wider scan also lengthens the step and the lead to the aim (0.1 deg/s axes),
    which conscan learns from its own dwells' times (move_time.py) and prices; without that it scans
    as in the paper's timing and the walk runs away from its estimate between scans."""
    import agent_svc.policies.conscan as conscan

    path = scenario_file(tmp_path, "random-walk.toml", sim={"timing": "servo"},
                         scenario={"start": "2025-08-21T20:00:00+07:00", "end": "2025-08-21T21:30:00+07:00"})
    scenario = load_scenario(path)
    priced = run_inprocess(scenario, "conscan", 1)
    monkeypatch.setattr(conscan, "lead_per_radius", lambda sums, xy, r: np.zeros(len(r)))
    unpriced = run_inprocess(scenario, "conscan", 1)
    radius = {name: float(np.median([s.scan_radius_deg for s in run["_result"].steps if s.scan_radius_deg > 0]))
              for name, run in (("priced", priced), ("unpriced", unpriced))}
    assert radius["priced"] < 0.8 * radius["unpriced"], radius
    assert priced["efficiency"] > unpriced["efficiency"] + 0.03, (priced["efficiency"], unpriced["efficiency"])
    assert priced["mae_deg"] < unpriced["mae_deg"], (priced["mae_deg"], unpriced["mae_deg"])
