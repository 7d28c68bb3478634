"""Adaptive dwell allocation (agent_svc/session.py, ScanPlan.n_scans): a step keeps the paper's
number of moves and dwells; the policy chooses how many are scans, the rest go on its estimate."""

from __future__ import annotations

import math

import pytest

from conftest import scenario_file
from agent_svc.policies import FitPolicy, ScanPlan, make_policy
from agent_svc.session import TrackingSession
from beamlock.inprocess import LocalTelescope, run_inprocess
from shared.scenario import load_scenario
from sim_svc.world import World

SHORT = {"start": "2025-08-21T23:00:00+07:00", "end": "2025-08-21T23:20:00+07:00"}


@pytest.fixture(scope="module")
def short_m33(tmp_path_factory):
    return load_scenario(scenario_file(tmp_path_factory.mktemp("alloc"), scenario=SHORT))


class Allocating(FitPolicy):
    """fit, scanning only n of the three points (n cycles through `pattern`), and recording what the
    session asked of it."""

    name = "allocating"

    def __init__(self, pattern, rotation_deg=0.0):
        super().__init__()
        self.pattern, self.rotation, self.step = list(pattern), rotation_deg, 0
        self.aim_at_calls: list[float] = []
        self.inputs = []

    def scan_plan(self, t_scan):
        plan = super().scan_plan(t_scan)
        n = self.pattern[self.step % len(self.pattern)]
        self.step += 1
        return ScanPlan(plan.x_deg, plan.y_deg, plan.radius_deg, n_scans=n, rotation_deg=self.rotation)

    def aim(self, step):
        self.inputs.append(step)
        if len(step.scans) == 3:
            return super().aim(step)
        return tuple(self.batch.position_at([step.t_aim])[0])

    def aim_at(self, t):
        self.aim_at_calls.append(t)
        return tuple(self.batch.position_at([t])[0])


def _session(scenario, policy):
    tel = LocalTelescope(World(scenario, speed=0.0), scenario)
    return TrackingSession(scenario, policy, tel).run()


def test_the_paper_protocol_is_three_scans_and_one_aim(short_m33):
    r = _session(short_m33, Allocating([3]))
    assert r.phase == "DONE"
    assert all(len(s.scan_x_deg) == 3 and s.aim_dwells == 1 for s in r.steps)


def test_unscanned_dwells_go_on_the_estimate_and_the_step_keeps_its_length(short_m33):
    paper = _session(short_m33, Allocating([3]))
    mixed_policy = Allocating([3, 0, 1, 2])
    mixed = _session(short_m33, mixed_policy)
    assert mixed.phase == "DONE"
    counts = [(len(s.scan_x_deg), s.aim_dwells) for s in mixed.steps[:8]]
    assert counts == [(3, 1), (0, 4), (1, 3), (2, 2)] * 2
    # Every step has four moves and four dwells under paper timing, scanned or not: as many steps, each
    # 14 s long; the aim dwell comes a move and a dwell (3.5 s) earlier for each scan not made.
    assert len(mixed.steps) == len(paper.steps)
    for a, b in zip(mixed.steps, mixed.steps[1:]):
        assert b.t - a.t == pytest.approx(14.0 + 3.5 * (len(b.scan_x_deg) - len(a.scan_x_deg)), abs=1e-6)
    # The policy was asked where to point each re-aimed dwell, one move and half a dwell apart.
    assert len(mixed_policy.aim_at_calls) == sum(s.aim_dwells - 1 for s in mixed.steps)
    # Every scan and aim dwell counts in the efficiency; fewer scans keep more of the signal.
    assert len(mixed.gains) == len(paper.gains) == 4 * len(paper.steps) + 1
    assert mixed.summary(short_m33, "m", 1, 0.0)["efficiency"] > paper.summary(short_m33, "p", 1, 0.0)["efficiency"]
    # The next step sees every dwell the last one put on the estimate.
    after_zero = mixed_policy.inputs[2]
    assert len(after_zero.previous_aims) == 4 and after_zero.previous_aim is after_zero.previous_aims[-1]
    assert len({round(d.t, 3) for d in after_zero.previous_aims}) == 4


def test_the_record_of_a_step_without_scans(short_m33):
    r = _session(short_m33, Allocating([0]))
    s = r.steps[5]
    assert s.scan_x_deg == [] and s.scan_snr_db == [] and s.scan_radius_deg == 0.0 and s.aim_dwells == 4
    assert s.error_deg is not None and math.isfinite(s.aim_snr_db)


def test_the_scan_pattern_turns_with_the_plan(short_m33):
    plain = _session(short_m33, Allocating([3])).steps[3]
    turned = _session(short_m33, Allocating([3], rotation_deg=60.0)).steps[3]
    # Turned by 60 deg, the 120-deg pattern's points sit where the unturned pattern has none.
    assert min(abs(turned.scan_y_deg[0] - y) for y in plain.scan_y_deg) > 0.3


@pytest.mark.parametrize("n", [4, -1, 1.5, True, None])
def test_a_policy_asking_for_an_impossible_scan_ends_the_session_in_error(short_m33, n):
    r = _session(short_m33, Allocating([n]))
    assert r.phase == "ERROR" and "scan dwells" in r.message and not r.steps


def test_conscan_skips_scans_once_it_is_sure_and_keeps_more_signal(tmp_path):
    # An hour and ten minutes of M33 with a 0.5 deg pointing-model error: conscan is sure of the
    # offset after about half an hour, and then scans on about two steps in three.
    sc = load_scenario(scenario_file(tmp_path, base="pointing-error.toml",
                                     scenario={"start": "2025-08-22T00:00:00+07:00", "end": "2025-08-22T01:10:00+07:00"}))
    skipping = run_inprocess(sc, "conscan", 1)
    steps = skipping["_result"].steps
    assert all(s.scan_x_deg for s in steps[:50])  # not while it acquires
    late = steps[len(steps) // 2:]
    assert 0.1 < sum(not s.scan_x_deg for s in late) / len(late) < 0.9
    from agent_svc.policies import ConscanPolicy

    scanning = ConscanPolicy(scan_radius_deg=1.0, may_skip=False)  # make_policy's conscan, never skipping
    always = TrackingSession(sc, scanning, LocalTelescope(World(sc, speed=0.0), sc)).run()
    assert all(s.scan_x_deg for s in always.steps)
    eff_always = always.summary(sc, "conscan", 1, 0.0)["efficiency"]
    assert skipping["efficiency"] > eff_always + 0.005
    assert skipping["mae_deg"] < 0.015 and skipping["max_deg"] < 0.08


def _allocated_steps(policy, target, ephemeris, n, rng, before_step=lambda i, plan: None):
    """Drive a policy through the allocating protocol with a Gaussian beam and the paper's measuring
    factor, no simulator: target(t), ephemeris(t) -> (x, y); before_step(i, plan) is told each step's
    plan before its dwells.  Returns (scans, mean error on the estimate) per step."""
    import numpy as np

    from agent_svc.policies import Dwell, StepInput
    from shared.physics import beam, coords
    from shared.physics.observation import scan_offsets_uv

    bw, move_s, dwell_s = 2.0, 2.5, 1.0

    def dwell(x, y, t):
        g = beam.gain(coords.separation_deg(x, y, *target(t)), bw) * rng.uniform(0.95, 1.0)
        return Dwell(x, y, g * 1000.0, 10 * math.log10(g * 1000.0), t)

    out, prev, t = [], [], 0.0
    for i in range(n):
        plan = policy.scan_plan(t + 7.0)
        before_step(i, plan)
        uv = scan_offsets_uv(plan.radius_deg)[:plan.n_scans]
        xs, ys = coords.from_local_offsets(plan.x_deg, plan.y_deg, uv[:, 0], uv[:, 1])
        scans = []
        for x, y in zip(xs, ys):
            t += move_s + dwell_s
            scans.append(dwell(float(x), float(y), t - dwell_s / 2))
        t_aim = t + move_s + dwell_s / 2
        ax, ay = policy.aim(StepInput(scans, prev[-1] if prev else None, t_aim, ephemeris(t_aim), bw, tuple(prev)))
        t += move_s + dwell_s
        prev = [dwell(ax, ay, t_aim)]
        errors = [coords.separation_deg(ax, ay, *target(t_aim))]
        for _ in range(3 - len(scans)):
            x, y = policy.aim_at(t + move_s + dwell_s / 2)
            t += move_s + dwell_s
            prev.append(dwell(x, y, t - dwell_s / 2))
            errors.append(coords.separation_deg(x, y, *target(t - dwell_s / 2)))
        policy.observe_aims(tuple(prev))
        out.append((len(scans), float(np.mean(errors))))
    return out


def test_conscan_scans_again_when_the_signal_drops_while_it_skips():
    """A source on its ephemeris until the beam jumps 0.3 deg off it (a pointing-model error
    appearing) at the start of a step conscan does not scan: the dwells on the estimate lose k e^2
    of their level, so the next step scans wide and has the source back at once.  Skipping is cheap
    and not capped here, so it skips runs of steps and only the level can make it scan."""
    import numpy as np

    from agent_svc.policies import ConscanPolicy

    ephemeris = lambda t: (40.0, 30.0 + 0.002 * t / 14.0)  # noqa: E731
    jump = {"step": None, "t": math.inf}
    target = lambda t: (ephemeris(t)[0] + (0.3 if t >= jump["t"] else 0.0), ephemeris(t)[1])  # noqa: E731

    def before_step(i, plan):
        if i >= 400 and plan.n_scans == 0 and jump["step"] is None:
            jump["step"], jump["t"] = i, 14.0 * i

    p = ConscanPolicy(scan_radius_deg=1.0, max_skips=10**6, skip_factor=1.0)
    p.reset(40.0, 30.0, 0.0, velocity=(0.0, 0.002 / 14.0))
    steps = _allocated_steps(p, target, ephemeris, 440, np.random.default_rng(5), before_step)
    j = jump["step"]
    assert j is not None and j < 420
    assert [n for n, _ in steps[j - 5:j]] == [0] * 5  # it was skipping before the jump
    assert max(e for _, e in steps[j - 40:j]) < 0.03
    assert steps[j] == (0, pytest.approx(0.3, abs=0.03))  # the jump, unscanned
    # (Without the level's alarm the filter trusts its old estimate: 0.2 deg off after that scan.)
    assert steps[j + 1][0] == 3 and steps[j + 1][1] < 0.06
    assert max(e for _, e in steps[j + 3:]) < 0.03
