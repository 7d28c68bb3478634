"""Message schemas of every payload on the bus, grouped by the service that owns them.

Angles are degrees, times are unix seconds (UTC; in simulation, the sim clock).
Ranges here are what a well-formed message may carry; the services apply their
own, tighter limits (soft limits, elevation mask) on top and say why they reject.
"""

from __future__ import annotations

from typing import Any

from shared.schema import Message, SchemaError, message, spec

ANGLE = 360.0
MOUNT_STATES = ("IDLE", "SLEWING", "TRACKING", "STOWED", "FAULT")
AGENT_PHASES = ("IDLE", "PARKED", "ACQUIRE", "TRACK", "DONE", "STOPPED", "ERROR")
AGENT_ENDED = ("DONE", "STOPPED", "ERROR")  # a session in one of these phases is over


# --- generic -------------------------------------------------------------------------

@message("reply")
class Reply(Message):
    """The answer to every command: accepted or rejected, and why."""

    accepted: bool
    reason: str = spec(default="")
    cmd_id: int = spec(0, None, default=0)
    data: dict = spec(default={})


@message("service.state")
class ServiceState(Message):
    """What any service answers on its state queryable."""

    service: str
    instance: str
    host: str
    pid: int = spec(0, None)
    started_t: float = spec(0, None)
    state: dict = spec(default={})


# --- mount ---------------------------------------------------------------------------

@message("mount.goto")
class MountGoto(Message):
    """Point the dish at X/Y or at Az/El (exactly one pair)."""

    commander: str
    x_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    y_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    az_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    el_deg: float | None = spec(-90.0, 90.0, default=None)
    track: bool = spec(default=True, doc="part of a tracking session (watchdog armed)")
    cmd_id: int = spec(0, None, default=0)

    def check(self) -> None:
        xy = (self.x_deg is not None, self.y_deg is not None)
        azel = (self.az_deg is not None, self.el_deg is not None)
        if xy == (True, True) and azel == (False, False):
            return
        if azel == (True, True) and xy == (False, False):
            return
        raise SchemaError("mount.goto: give exactly one of (x_deg, y_deg) or (az_deg, el_deg)")


@message("command")
class Command(Message):
    """A verb with no arguments but who sends it (mount stop, stow, home, heartbeat; agent stop)."""

    commander: str
    reason: str = spec(default="")
    cmd_id: int = spec(0, None, default=0)


@message("mount.state")
class MountState(Message):
    state: str = spec(choices=MOUNT_STATES)
    reason: str
    commanded_x_deg: float
    commanded_y_deg: float
    measured_x_deg: float
    measured_y_deg: float
    measured_az_deg: float
    measured_el_deg: float
    arrived: bool
    cmd_id: int = spec(0, None)
    commander: str
    hw_t: float = spec(doc="hardware time of the reading")


# --- SDR -----------------------------------------------------------------------------

@message("sdr.dwell")
class DwellRequest(Message):
    duration_s: float = spec(1e-3, 3600.0)
    dwell_id: int = spec(0, None, default=0)
    label: str = spec(default="", doc="what the dwell is for: scan, aim, park")


@message("sdr.snr")
class SnrMeasurement(Message):
    """One dwell's SNR; the dwell reply and the published SNR stream."""

    dwell_id: int = spec(0, None)
    label: str
    t_start: float
    t_end: float
    snr_db: float = spec(finite=False)
    snr_linear: float = spec(0.0, None)
    carrier_power: float = spec(finite=False)
    noise_power: float = spec(0.0, None)
    n_samples: int = spec(1, None)


# --- ephemeris -----------------------------------------------------------------------

@message("ephemeris.position_query")
class PositionQuery(Message):
    """Where is `target` at `times`?  The target is a target spec map (see shared.targets)."""

    target: dict
    times: list[float]
    site: dict | None = spec(default=None, doc="a [site] table; default: the service's own site")

    def check(self) -> None:
        if not self.times:
            raise SchemaError("ephemeris.position_query: field 'times' must not be empty")
        if len(self.times) > 100_000:
            raise SchemaError("ephemeris.position_query: field 'times' has more than 100000 entries")


@message("ephemeris.position")
class Position(Message):
    target: str
    times: list[float]
    ra_deg: list[float] | None
    dec_deg: list[float] | None
    az_deg: list[float]
    el_deg: list[float]
    x_deg: list[float]
    y_deg: list[float]
    above_limit: list[bool]
    el_limit_deg: float


# --- sim (hardware side of the mount's and SDR's sim drivers) ---------------------------

@message("sim.hw_goto")
class HwGoto(Message):
    x_deg: float = spec(-ANGLE, ANGLE)
    y_deg: float = spec(-ANGLE, ANGLE)
    rate_x_deg_s: float = spec(1e-6, 100.0)
    rate_y_deg_s: float = spec(1e-6, 100.0)


@message("sim.hw_pose")
class HwPose(Message):
    """Encoder reading after a motion (or on a read)."""

    t: float
    x_enc_deg: float
    y_enc_deg: float
    moving: bool
    t_start: float = spec(default=0.0)
    stopped: bool = spec(default=False, doc="the motion was cut short by a stop")


@message("sim.hw_empty")
class HwEmpty(Message):
    pass


@message("sim.hw_iq_request")
class HwIqRequest(Message):
    duration_s: float = spec(1e-3, 3600.0)


@message("sim.hw_iq")
class HwIq(Message):
    t_start: float
    t_end: float
    sample_rate_hz: float = spec(1.0, None)
    carrier_bin: int = spec(0, None)
    iq: bytes = spec(doc="complex64 little-endian samples")


@message("sim.load")
class SimLoad(Message):
    scenario: dict
    seed: int = spec(0, 2**32 - 1)


@message("sim.truth_query")
class TruthQuery(Message):
    t: float


@message("sim.truth")
class Truth(Message):
    t: float
    target_x_deg: float
    target_y_deg: float
    target_el_deg: float
    beam_x_deg: float
    beam_y_deg: float
    error_deg: float
    gain: float


# --- agent ---------------------------------------------------------------------------

@message("agent.start")
class AgentStart(Message):
    scenario: dict
    policy: str
    seed: int | None = spec(0, 2**32 - 1, default=None, doc="default: the scenario's seed")
    record_path: str = spec(default="")
    session_id: str = spec(default="")
    model: str = spec(default="", doc="learned policies: a model file or registry:NAME; default models/<policy>")


@message("agent.model")
class AgentModel(Message):
    """Switch the running session's learned policy to another model, between steps."""

    model: str = spec(doc="a model file or directory, or registry:NAME (fetched from trainer_svc)")


@message("trainer.model_query")
class ModelQuery(Message):
    name: str


@message("trainer.models")
class ModelList(Message):
    models: list[dict]


@message("trainer.model")
class ModelBlob(Message):
    name: str
    card: dict
    weights: bytes


@message("trainer.progress")
class TrainingProgress(Message):
    run: str
    policy: str
    timesteps: int = spec(0, None)
    total: int = spec(0, None)
    mae_deg: float | None = spec(default=None)
    max_deg: float | None = spec(default=None)
    mean_reward: float | None = spec(default=None)
    done: bool = spec(default=False)


@message("agent.step")
class AgentStep(Message):
    """One step of a session: what was commanded, measured, estimated, and the truth if known."""

    session_id: str
    step: int = spec(0, None)
    phase: str = spec(choices=AGENT_PHASES)
    t: float
    scan_x_deg: list[float]
    scan_y_deg: list[float]
    scan_snr_db: list[float]
    scan_radius_deg: float
    aim_cmd_x_deg: float
    aim_cmd_y_deg: float
    aim_x_deg: float
    aim_y_deg: float
    aim_snr_db: float
    est_x_deg: float
    est_y_deg: float
    true_x_deg: float | None = spec(default=None)
    true_y_deg: float | None = spec(default=None)
    error_deg: float | None = spec(default=None)
    scored: bool = spec(default=False)


@message("agent.status")
class AgentStatus(Message):
    session_id: str
    phase: str = spec(choices=AGENT_PHASES)
    policy: str
    t: float
    step: int
    error_deg: float | None
    snr_db: float | None
    message: str = spec(default="")
    summary: dict = spec(default={})
    scenario: str = spec(default="", doc="the session's scenario name")
    target: dict = spec(default={}, doc="the session's target spec (shared.targets), for viewers")


def body_of(obj: Any) -> dict:
    return obj.to_body() if isinstance(obj, Message) else dict(obj)
