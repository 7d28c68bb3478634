"""Message schemas of every payload on the bus, grouped by the service that owns them.

Angles are degrees, times are unix seconds (UTC; in simulation, the sim clock).
Ranges here are what a well-formed message may carry; the services apply their
own, tighter limits (soft limits, elevation mask) on top and say why they reject.
"""

from __future__ import annotations

from typing import Any

from shared.protocol.policies import TRAINABLE
from shared.protocol.states import ENDED, JobState, MountStatus, SessionPhase
from shared.fields import MAX_MAP_BYTES, SchemaError, spec
from shared.protocol.schema import MAX_PAYLOAD_BYTES, MAX_SRC_LEN, Message, message

ANGLE = 360.0
# As plain strings: what travels, and what an error lists.
MOUNT_STATES = tuple(s.value for s in MountStatus)
AGENT_PHASES = tuple(p.value for p in SessionPhase)
AGENT_ENDED = tuple(p.value for p in SessionPhase if p in ENDED)  # a session in one of these phases is over

# Limits other than the schema's defaults (256 characters a string, 16 KiB a map, 1024 items a list;
# shared/protocol/schema.py).  What a client sends in a map (a scenario, a target spec, a site) is held to 16 KiB
# (a shipped scenario is 2 to 3 KB, with every [mount], [receiver] and [sim] key); a reason may quote
# such input (a repr can be 4 times longer), so it holds 64 KiB; the texts that quote a reason hold one
# more note; a state holds a service's last status.
INPUT_MAP_BYTES = 16 * 1024
REASON_LEN = 64 * 1024
QUOTING_LEN = REASON_LEN + 4096  # mount.state's reason (a halt, a driver's error) and agent.status's message
PATH_LEN = 4096  # PATH_MAX: a file or directory on the agent's host
NOTE_LEN = 1024  # an operator's note, appended to the mount's halt reason
TIMES_LEN = 100_000  # entries of an ephemeris query and of its answer
IQ_LEN = 8 * (1 << 20)  # bytes of the largest IQ block: 2**20 complex64 samples (ReceiverConfig's maximum)


# --- generic -------------------------------------------------------------------------

@message("reply")
class Reply(Message):
    """The answer to every command: accepted or rejected, and why."""

    accepted: bool
    reason: str = spec(default="", max_len=REASON_LEN)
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
    state: dict = spec(default={}, max_bytes=16 * MAX_MAP_BYTES)


# --- mount ---------------------------------------------------------------------------

@message("mount.goto")
class MountGoto(Message):
    """Point the dish at X/Y or at Az/El (exactly one pair)."""

    commander: str = spec(max_len=MAX_SRC_LEN)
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

    commander: str = spec(max_len=MAX_SRC_LEN)
    reason: str = spec(default="", max_len=NOTE_LEN)
    cmd_id: int = spec(0, None, default=0)


@message("mount.state")
class MountState(Message):
    state: str = spec(choices=MOUNT_STATES)
    reason: str = spec(max_len=QUOTING_LEN)
    commanded_x_deg: float
    commanded_y_deg: float
    measured_x_deg: float
    measured_y_deg: float
    measured_az_deg: float
    measured_el_deg: float
    arrived: bool
    cmd_id: int = spec(0, None)
    commander: str = spec(max_len=MAX_SRC_LEN)
    hw_t: float = spec(doc="hardware time of the reading")
    geometry: str = spec(choices=("xy", "azel"), default="xy", doc="the axes the mount turns")
    measured_axis1_deg: float | None = spec(-2 * ANGLE, 2 * ANGLE, default=None,
                                            doc="the encoders in the mount's own axes: X, or Az with its wrap")
    measured_axis2_deg: float | None = spec(-2 * ANGLE, 2 * ANGLE, default=None)


# --- SDR -----------------------------------------------------------------------------

@message("sdr.dwell")
class DwellRequest(Message):
    duration_s: float = spec(1e-3, 3600.0)
    dwell_id: int = spec(0, None, default=0)
    label: str = spec(default="", doc="what the dwell is for: scan, aim, park")
    # Where the dish was sent and where its encoders say it arrived (mount X/Y, the sky frame):
    # a recording annotates each dwell with them, and a spectrum needs the direction for LSRK.
    commanded_x_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    commanded_y_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    measured_x_deg: float | None = spec(-ANGLE, ANGLE, default=None)
    measured_y_deg: float | None = spec(-ANGLE, ANGLE, default=None)


@message("sdr.record")
class IqRecord(Message):
    """Record every dwell's IQ of a session as SigMF: <directory>/<session_id>.sigmf-data and -meta,
    written by the SDR service on its own host."""

    directory: str = spec(max_len=PATH_LEN)
    session_id: str = spec(max_len=MAX_SRC_LEN, doc="names the files: letters, digits, '_', '.', '-'")
    check_only: bool = spec(default=False, doc="only check that the recording could start (a start's checks)")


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
    """Where is `target` at `times`?  The target is a target spec map (see shared.physics.targets)."""

    target: dict = spec(max_bytes=INPUT_MAP_BYTES)
    times: list[float] = spec(max_items=TIMES_LEN)
    site: dict | None = spec(default=None, max_bytes=INPUT_MAP_BYTES, doc="a [site] table; default: the service's own site")

    def check(self) -> None:
        if not self.times:
            raise SchemaError("ephemeris.position_query: field 'times' must not be empty")
        if len(self.times) > TIMES_LEN:
            raise SchemaError(f"ephemeris.position_query: field 'times' has more than {TIMES_LEN} entries")


@message("ephemeris.position")
class Position(Message):
    target: str = spec(max_len=INPUT_MAP_BYTES, doc="the target spec's name: as long as the spec allows")
    times: list[float] = spec(max_items=TIMES_LEN)
    ra_deg: list[float] | None = spec(max_items=TIMES_LEN)
    dec_deg: list[float] | None = spec(max_items=TIMES_LEN)
    az_deg: list[float] = spec(max_items=TIMES_LEN)
    el_deg: list[float] = spec(max_items=TIMES_LEN)
    x_deg: list[float] = spec(max_items=TIMES_LEN)
    y_deg: list[float] = spec(max_items=TIMES_LEN)
    above_limit: list[bool] = spec(max_items=TIMES_LEN)
    el_limit_deg: float


# --- sim (hardware side of the mount's and SDR's sim drivers) ---------------------------

@message("sim.hw_goto")
class HwGoto(Message):
    """Drive the simulated mount's axes: X/Y, or Az/El on an Az/El mount (shared/physics/mount_geometry.py)."""

    axis1_deg: float = spec(-2 * ANGLE, 2 * ANGLE)
    axis2_deg: float = spec(-2 * ANGLE, 2 * ANGLE)
    rate1_deg_s: float = spec(1e-6, 100.0)
    rate2_deg_s: float = spec(1e-6, 100.0)


@message("sim.hw_pose")
class HwPose(Message):
    """Encoder reading after a motion (or on a read)."""

    t: float
    axis1_enc_deg: float
    axis2_enc_deg: float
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
    iq: bytes = spec(doc="complex64 little-endian samples", max_len=IQ_LEN)


@message("sim.load")
class SimLoad(Message):
    scenario: dict = spec(max_bytes=INPUT_MAP_BYTES)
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
    scenario: dict = spec(max_bytes=INPUT_MAP_BYTES)
    policy: str
    seed: int | None = spec(0, 2**32 - 1, default=None, doc="default: the scenario's seed")
    record_path: str = spec(default="", max_len=PATH_LEN)
    session_id: str = spec(default="", max_len=MAX_SRC_LEN)
    model: str = spec(default="", max_len=PATH_LEN, doc="learned policies: a model file or registry:NAME; default models/<policy>")
    preempt: bool = spec(default=False, doc="stop a running session first (else a running session refuses this start)")
    record_iq: str = spec(default="", max_len=PATH_LEN,
                          doc="a directory on the SDR's host for the session's IQ as SigMF; default: the scenario's [agent] record_iq")


@message("agent.model")
class AgentModel(Message):
    """Switch the running session's learned policy to another model, between steps."""

    model: str = spec(doc="a model file or directory, or registry:NAME (fetched from trainer_svc)", max_len=PATH_LEN)


@message("trainer.model_query")
class ModelQuery(Message):
    name: str


@message("trainer.models")
class ModelList(Message):
    models: list[dict]


@message("trainer.model")
class ModelBlob(Message):
    name: str
    card: dict = spec(max_bytes=4 * MAX_MAP_BYTES)
    weights: bytes = spec(max_len=MAX_PAYLOAD_BYTES, doc="bounded by the payload's own limit")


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
    job_id: str = spec(default="", doc="a job's progress, from the worker that runs it; \"\" for a local run")
    worker: str = spec(default="")
    efficiency: float | None = spec(default=None, doc="the held-out evaluation's signal kept")
    steps_per_s: float | None = spec(default=None, doc="training steps a second since the run (or attempt) began")


# --- training workers and their jobs ----------------------------------------------------

JOB_STATES = tuple(j.value for j in JobState)
JOB_ENDS = tuple(j.value for j in (JobState.DONE, JobState.FAILED, JobState.CANCELLED))  # what a worker reports when a job ends on it
JOB_KINDS = ("train", "tune")
MAX_TIMESTEPS = 1_000_000_000


@message("trainer.job")
class TrainJob(Message):
    """A training job, as `beamlock train --remote` submits it to the trainer's job board."""

    policy: str = spec(choices=TRAINABLE)
    timesteps: int = spec(1, MAX_TIMESTEPS)
    seed: int = spec(0, 2**31 - 1, default=0)
    eval_every: int = spec(1, MAX_TIMESTEPS, default=20_000, doc="steps between evaluations and checkpoints")
    name: str = spec(default="", max_len=64, doc="the model's registry name (default: <policy>-<job id>)")
    worker: str = spec(default="", max_len=MAX_SRC_LEN, doc="the worker to run it on (default: any idle one)")
    command: str = spec(default="", max_len=NOTE_LEN, doc="the command line that submitted it, for the card")
    kind: str = spec(choices=JOB_KINDS, default="train",
                     doc="train: one model, registered; tune: trials of a shared Optuna study, `timesteps` each")
    overrides: dict = spec(default={}, doc="train: hyperparameters (and an `env` map) over hyperparams.yaml's")
    study: str = spec(default="", max_len=64, doc="tune: the study's name")
    storage: str = spec(default="", max_len=256, doc="tune: the study server, grpc://HOST:PORT")
    complete_trials: int = spec(0, 100_000, default=0, doc="tune: run trials until the study has this many complete")
    prune_above: float | None = spec(0.0, None, default=None, doc="tune: also prune trials whose MAE exceeds it (deg)")

    def check(self) -> None:
        if self.kind == "tune":
            if not (self.study and self.storage.startswith("grpc://") and self.complete_trials >= 1):
                raise SchemaError("trainer.job: a tune job needs its study, a grpc:// storage and complete_trials >= 1")
            if self.name:
                raise SchemaError("trainer.job: a tune job registers no model: it takes no name")
        elif self.study or self.storage or self.complete_trials or self.prune_above is not None:
            raise SchemaError("trainer.job: study, storage, complete_trials and prune_above are for a tune job")


@message("trainer.job_ref")
class JobRef(Message):
    job_id: str = spec(max_len=64)


@message("trainer.jobs")
class JobList(Message):
    jobs: list[dict] = spec(max_bytes=4 * MAX_MAP_BYTES)


@message("trainer.checkpoint")
class JobCheckpoint(Message):
    """A running job's checkpoint (the whole PPO model), kept by the board to resume the job on
    another worker if this one is lost."""

    job_id: str = spec(max_len=64)
    attempt: int = spec(1, None)
    timesteps: int = spec(0, None)
    blob: bytes = spec(max_len=MAX_PAYLOAD_BYTES, doc="the checkpoint's ppo.zip")


@message("trainer.job_end")
class JobEnd(Message):
    """A worker's last word on a job: done (with the model to register), failed or cancelled."""

    job_id: str = spec(max_len=64)
    attempt: int = spec(1, None)
    state: str = spec(choices=JOB_ENDS)
    reason: str = spec(default="", max_len=REASON_LEN)
    card: dict = spec(default={}, max_bytes=4 * MAX_MAP_BYTES)
    weights: bytes = spec(default=b"", max_len=MAX_PAYLOAD_BYTES, doc="policy.pt, for a done job")


@message("worker.run")
class WorkerRun(Message):
    """The board hands a job to one worker; a resumed job carries its last checkpoint."""

    job_id: str = spec(max_len=64)
    attempt: int = spec(1, None)
    job: dict = spec(doc="the trainer.job's fields")
    checkpoint: bytes = spec(default=b"", max_len=MAX_PAYLOAD_BYTES)


@message("worker.state")
class WorkerState(Message):
    worker: str = spec(max_len=MAX_SRC_LEN)
    host: str
    device: str = spec(choices=("cpu", "cuda"))
    cores: int = spec(1, None)
    busy: bool
    job_id: str = spec(default="", max_len=64)
    timesteps: int = spec(0, None, default=0)
    total: int = spec(0, None, default=0)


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
    aim_snr_db: float       # the mean (dB) over the step's dwells on the estimate
    est_x_deg: float
    est_y_deg: float
    true_x_deg: float | None = spec(default=None)
    true_y_deg: float | None = spec(default=None)
    error_deg: float | None = spec(default=None, doc="at the aim dwell; the mean over the step's dwells on the estimate")
    scored: bool = spec(default=False)
    aim_dwells: int = spec(1, 16, default=1, doc="the step's dwells on the estimate: the aim, and those not scanned")


@message("agent.status")
class AgentStatus(Message):
    session_id: str
    phase: str = spec(choices=AGENT_PHASES)
    policy: str
    t: float
    step: int
    error_deg: float | None
    snr_db: float | None
    message: str = spec(default="", max_len=QUOTING_LEN)
    summary: dict = spec(default={})
    scenario: str = spec(default="", doc="the session's scenario name")
    target: dict = spec(default={}, doc="the session's target spec (shared.physics.targets), for viewers")


def body_of(obj: Any) -> dict:
    return obj.to_body() if isinstance(obj, Message) else dict(obj)
