"""The mount's, a session's and a job's states, each with its one transition table
(shared/protocol/states.py), and what keeps to them."""

from __future__ import annotations

import threading

import pytest

from shared.protocol.states import (JOB_TRANSITIONS, MOUNT_TRANSITIONS, SESSION_TRANSITIONS, IllegalTransition, JobState,
                           MountStatus, SessionPhase, check_transition)


@pytest.mark.parametrize("table, kind", [(MOUNT_TRANSITIONS, MountStatus), (SESSION_TRANSITIONS, SessionPhase),
                                         (JOB_TRANSITIONS, JobState)])
def test_every_state_has_its_row_and_every_target_is_a_state(table, kind):
    assert set(table) == set(kind)
    assert all(set(targets) <= set(kind) for targets in table.values())


def test_a_transition_outside_the_table_is_refused_and_the_same_state_is_not_a_transition():
    assert check_transition(MOUNT_TRANSITIONS, "IDLE", "SLEWING") is MountStatus.SLEWING
    assert check_transition(MOUNT_TRANSITIONS, "FAULT", "FAULT") is MountStatus.FAULT  # a new reason
    with pytest.raises(IllegalTransition, match="FAULT -> SLEWING"):
        check_transition(MOUNT_TRANSITIONS, "FAULT", "SLEWING")
    with pytest.raises(IllegalTransition, match="done -> running"):
        check_transition(JOB_TRANSITIONS, JobState.DONE, JobState.RUNNING)
    with pytest.raises(IllegalTransition, match="TRACK -> ACQUIRE"):
        check_transition(SESSION_TRANSITIONS, SessionPhase.TRACK, SessionPhase.ACQUIRE)


def test_a_move_queued_before_a_fault_does_not_move_the_dish_after_it():
    """Two gotos of one session, the first cut by a lost link: the second, queued behind it, is
    voided by the fault (only a stop or home clears it) instead of driving the dish."""
    from mount_svc.core import MountCore
    from shared.protocol.states import MountFault as Fault
    from mount_svc.drivers.base import DriverPose, LinkDown
    from shared.config import Config
    from shared.protocol.messages import MountGoto

    release, calls = threading.Event(), []

    class Driver:
        def goto(self, x, y, rx, ry):
            calls.append((x, y))
            release.wait(5)
            raise LinkDown("no answer")

        def read(self):
            return DriverPose(0.0, 0.0, 0.0)

        def stop(self):
            pass

        def home(self):
            return None

        def close(self):
            pass

    core = MountCore(Driver(), Config(), lambda m: None)
    try:
        for x in (5.0, 6.0):
            assert core.handle("goto", MountGoto(commander="agent/a", x_deg=x, y_deg=20.0), "agent/a").accepted
        release.set()
        done = threading.Event()
        core.motion.submit(done.set)
        assert done.wait(5)
        assert calls == [(5.0, 20.0)] and core.snap.state == "FAULT" and core.snap.fault is Fault.LINK
    finally:
        core.close()
