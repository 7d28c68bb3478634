"""The states of the mount, a tracking session and a training job, each with its one table of the
transitions it may make (any state may also be set again, with a new reason).  A transition outside
its table is a bug, and IllegalTransition says which."""

from __future__ import annotations

from enum import StrEnum


class MountStatus(StrEnum):
    IDLE = "IDLE"
    SLEWING = "SLEWING"
    TRACKING = "TRACKING"
    STOWED = "STOWED"
    FAULT = "FAULT"


class MountFault(StrEnum):
    """Why the mount is in FAULT, which says what clears it (mount.state's `fault`)."""

    NONE = ""              # not in FAULT
    LINK = "link"          # the driver's link is down: asked again each second, cleared when it answers
    HARDWARE = "hardware"  # the rotator refused or faulted: waits for a stop or home from a person
    HALT = "halt"          # a stop that did not get through: sent again each second until it does


class SessionPhase(StrEnum):
    IDLE = "IDLE"
    PARKED = "PARKED"      # the target is below the limit: the dish stowed, the session waits
    WAIT = "WAIT"          # the aim is out of the mount's reach (its limits, the keyhole): the dish holds, the session waits
    ACQUIRE = "ACQUIRE"
    TRACK = "TRACK"
    DONE = "DONE"
    STOPPED = "STOPPED"
    ERROR = "ERROR"


class JobState(StrEnum):
    RUNNING = "running"
    LOST = "lost"          # its worker went away: it waits for another
    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


M, P, J = MountStatus, SessionPhase, JobState
ENDED = frozenset({P.DONE, P.STOPPED, P.ERROR})  # a session in one of these is over
MOUNT_TRANSITIONS = {
    # A move starts from anywhere but FAULT (which a stop or home clears), ends where it was going (or
    # IDLE, cut short) or in FAULT; a goto within the deadband arrives without moving.
    M.IDLE: {M.SLEWING, M.TRACKING, M.FAULT},
    M.SLEWING: {M.IDLE, M.TRACKING, M.STOWED, M.FAULT},
    M.TRACKING: {M.SLEWING, M.IDLE, M.FAULT},
    M.STOWED: {M.SLEWING, M.TRACKING, M.IDLE, M.FAULT},
    M.FAULT: {M.IDLE},
}
SESSION_TRANSITIONS = {
    P.IDLE: {P.PARKED, P.ACQUIRE, P.WAIT} | ENDED,
    P.PARKED: {P.ACQUIRE, P.WAIT} | ENDED,
    P.ACQUIRE: {P.TRACK, P.PARKED, P.WAIT} | ENDED,
    P.TRACK: {P.PARKED, P.WAIT} | ENDED,
    P.WAIT: {P.ACQUIRE, P.TRACK, P.PARKED} | ENDED,
    **{end: set() for end in ENDED},
}
JOB_TRANSITIONS = {
    J.RUNNING: {J.LOST, J.DONE, J.FAILED, J.CANCELLED},
    J.LOST: {J.RUNNING, J.CANCELLED},
    **{end: set() for end in (J.DONE, J.FAILED, J.CANCELLED)},
}


class IllegalTransition(RuntimeError):
    pass


def check_transition(table: dict, old: str, new: str) -> str:
    """new, where the table lets old go there (or new is old); IllegalTransition otherwise."""
    if new != old and new not in table[old]:
        raise IllegalTransition(f"{old} -> {new} is not a transition of {type(next(iter(table))).__name__}")
    return type(next(iter(table)))(new)
