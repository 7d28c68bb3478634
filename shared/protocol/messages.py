"""Message schemas of every payload on the bus, grouped by the service that owns them.

Angles are degrees, times are unix seconds (UTC; in simulation, the sim clock).
Ranges here are what a well-formed message may carry; the services apply their
own, tighter limits (soft limits, elevation mask) on top and say why they reject.
"""

from __future__ import annotations

from typing import Literal, Union

import msgspec

from shared.protocol.policies import TRAINABLE
from shared.protocol.states import ENDED, JobState, MountFault, MountStatus, SessionPhase
from shared.fields import MAX_MAP_BYTES, Finite, Int, SchemaError, Str, UnixTime, blob, integer, listing, mapping, real, text
from shared.protocol.schema import MAX_PAYLOAD_BYTES, MAX_SRC_LEN, Message, message

ANGLE = 360.0
# As plain strings: what travels, and what an error lists.
MOUNT_STATES = tuple(s.value for s in MountStatus)
AGENT_PHASES = tuple(p.value for p in SessionPhase)
AGENT_ENDED = tuple(p.value for p in SessionPhase if p in ENDED)  # a session in one of these phases is over

# Limits other than the schema's defaults (256 characters a string, 16 KiB a map, 1024 items a list;
# shared/fields.py).  What a client sends in a map (a scenario, a target spec, a site) is held to 16 KiB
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

class ReplyData(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, tag_field="kind"):
    """What a reply carries beyond accepted and why: one kind of answer a Struct, tagged by `kind`."""


class SessionStarted(ReplyData, tag="session_started"):
    """agent/cmd/start: the session, its record file and, if recording, its IQ's SigMF metadata file."""

    session_id: text(MAX_SRC_LEN)
    record: text(PATH_LEN)
    record_iq: text(PATH_LEN) = ""


class RecordingStarted(ReplyData, tag="recording_started"):
    """sdr/cmd/record: the SigMF files the SDR service writes, on its host."""

    meta: text(PATH_LEN)
    data: text(PATH_LEN)


class SimLoaded(ReplyData, tag="sim_loaded"):
    """sim/cmd/load: the sim clock at the scenario's start."""

    t: Finite


class JobAccepted(ReplyData, tag="job_accepted"):
    """trainer/cmd/submit: the job's id and the worker it went to ("" while it waits for one)."""

    job_id: text(64)
    worker: text(MAX_SRC_LEN)


class ModelRegistered(ReplyData, tag="model_registered"):
    """trainer/cmd/job_end of a done job: the registry name its model was given."""

    model: text(64)


class MountFaulted(ReplyData, tag="mount_fault"):
    """A mount command refused because the mount is in FAULT: why it is, which says what clears it."""

    fault: MountFault


class Unreachable(ReplyData, tag="unreachable"):
    """A mount goto refused because its direction is out of the mount's reach (the elevation mask, a
    soft or axis limit, the zenith keyhole): not a fault; a tracker waits for the target to come back."""


ReplyPayload = Union[SessionStarted, RecordingStarted, SimLoaded, JobAccepted, ModelRegistered, MountFaulted,
                     Unreachable]


@message("reply")
class Reply(Message):
    """The answer to every command: accepted or rejected, and why, and what else the verb answers."""

    accepted: bool
    reason: text(REASON_LEN) = ""
    cmd_id: integer(0, None) = 0
    data: ReplyPayload | None = None

    def to_body(self) -> dict:
        body = super().to_body()
        if self.data is not None:
            body["data"] = msgspec.to_builtins(self.data)
        return body


@message("service.state")
class ServiceState(Message):
    """What any service answers on its state queryable."""

    service: Str
    instance: Str
    host: Str
    pid: integer(0, None)
    started_t: real(0, None)
    state: mapping(16 * MAX_MAP_BYTES) = {}


# --- mount ---------------------------------------------------------------------------

@message("mount.goto")
class MountGoto(Message):
    """Point the dish at X/Y or at Az/El (exactly one pair)."""

    commander: text(MAX_SRC_LEN)
    x_deg: real(-ANGLE, ANGLE) | None = None
    y_deg: real(-ANGLE, ANGLE) | None = None
    az_deg: real(-ANGLE, ANGLE) | None = None
    el_deg: real(-90.0, 90.0) | None = None
    track: bool = True  # part of a tracking session (watchdog armed)
    cmd_id: integer(0, None) = 0
    # After arriving, follow the sky at this X/Y rate until the next command (program track: a dwell
    # on the move); X/Y only.  The sim and rotctld drivers follow it; a driver that cannot holds still.
    rate_x_deg_s: real(-10.0, 10.0) | None = None
    rate_y_deg_s: real(-10.0, 10.0) | None = None
    # An Az/El mount's cable wrap: of the azimuth's turns that point there, take the one nearest this
    # (a pass planned to hold on one turn, shared/physics/passes.py); without it, the one nearest where
    # the dish is.  An X/Y mount has no wrap and ignores it.
    near_az_deg: real(-540.0, 540.0) | None = None

    def check(self) -> None:
        if (self.rate_x_deg_s is None) != (self.rate_y_deg_s is None):
            raise SchemaError("mount.goto: give both rate_x_deg_s and rate_y_deg_s, or neither")
        if self.rate_x_deg_s is not None and self.x_deg is None:
            raise SchemaError("mount.goto: rate_x_deg_s and rate_y_deg_s go with x_deg and y_deg")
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

    commander: text(MAX_SRC_LEN)
    reason: text(NOTE_LEN) = ""
    cmd_id: integer(0, None) = 0


@message("mount.state")
class MountState(Message):
    state: Literal[MOUNT_STATES]
    reason: text(QUOTING_LEN)
    commanded_x_deg: Finite
    commanded_y_deg: Finite
    measured_x_deg: Finite
    measured_y_deg: Finite
    measured_az_deg: Finite
    measured_el_deg: Finite
    arrived: bool
    cmd_id: integer(0, None)
    commander: text(MAX_SRC_LEN)
    hw_t: real()  # hardware time of the reading
    geometry: Literal["xy", "azel"] = "xy"  # the axes the mount turns
    # the encoders in the mount's own axes: X, or Az with its wrap
    measured_axis1_deg: real(-2 * ANGLE, 2 * ANGLE) | None = None
    measured_axis2_deg: real(-2 * ANGLE, 2 * ANGLE) | None = None
    fault: MountFault = MountFault.NONE  # in FAULT: why (link, hardware, halt), which says what clears it


# --- SDR -----------------------------------------------------------------------------

@message("sdr.dwell")
class DwellRequest(Message):
    duration_s: real(1e-3, 3600.0)
    dwell_id: integer(0, None) = 0
    label: text() = ""  # what the dwell is for: scan, aim, park
    # Where the dish was sent and where its encoders say it arrived (mount X/Y, the sky frame):
    # a recording annotates each dwell with them, and a spectrum needs the direction for LSRK.
    commanded_x_deg: real(-ANGLE, ANGLE) | None = None
    commanded_y_deg: real(-ANGLE, ANGLE) | None = None
    measured_x_deg: real(-ANGLE, ANGLE) | None = None
    measured_y_deg: real(-ANGLE, ANGLE) | None = None


@message("sdr.record")
class IqRecord(Message):
    """Record every dwell's IQ of a session as SigMF: <directory>/<session_id>.sigmf-data and -meta,
    written by the SDR service on its own host."""

    directory: text(PATH_LEN)
    session_id: text(MAX_SRC_LEN)  # names the files: letters, digits, '_', '.', '-'
    check_only: bool = False  # only check that the recording could start (a start's checks)


@message("sdr.snr")
class SnrMeasurement(Message):
    """One dwell's SNR; the dwell reply and the published SNR stream."""

    dwell_id: integer(0, None)
    label: Str
    t_start: Finite
    t_end: Finite
    snr_db: real(finite=False)
    snr_linear: real(0.0, None)
    carrier_power: real(finite=False)
    noise_power: real(0.0, None)
    n_samples: integer(1, None)
    # RFI flagging (sdr_svc/flagging.py): the fraction of the samples excised, the spectral bins left
    # out of the noise floor, and the dwell's quality (1 clean; 0 interference on the beacon)
    flagged: real(0.0, 1.0) = 0.0
    flagged_bins: integer(0, None) = 0
    quality: real(0.0, 1.0) = 1.0


# --- ephemeris -----------------------------------------------------------------------

@message("ephemeris.position_query")
class PositionQuery(Message):
    """Where is `target` at `times`?  The target is a target spec map (see shared.physics.targets)."""

    target: mapping(INPUT_MAP_BYTES)
    times: listing(UnixTime, TIMES_LEN)  # 1900-2200; the service asks them within years of its clock
    site: mapping(INPUT_MAP_BYTES) | None = None  # a [site] table; default: the service's own site

    def check(self) -> None:
        if not self.times:
            raise SchemaError("ephemeris.position_query: field 'times' must not be empty")
        if len(self.times) > TIMES_LEN:
            raise SchemaError(f"ephemeris.position_query: field 'times' has more than {TIMES_LEN} entries")


@message("ephemeris.position")
class Position(Message):
    target: text(INPUT_MAP_BYTES)  # the target spec's name: as long as the spec allows
    times: listing(Finite, TIMES_LEN)
    ra_deg: listing(Finite, TIMES_LEN) | None
    dec_deg: listing(Finite, TIMES_LEN) | None
    az_deg: listing(Finite, TIMES_LEN)
    el_deg: listing(Finite, TIMES_LEN)
    x_deg: listing(Finite, TIMES_LEN)
    y_deg: listing(Finite, TIMES_LEN)
    above_limit: listing(bool, TIMES_LEN)
    el_limit_deg: Finite


# --- sim (hardware side of the mount's and SDR's sim drivers) ---------------------------

@message("sim.hw_goto")
class HwGoto(Message):
    """Drive the simulated mount's axes: X/Y, or Az/El on an Az/El mount (shared/physics/mount_geometry.py)."""

    axis1_deg: real(-2 * ANGLE, 2 * ANGLE)
    axis2_deg: real(-2 * ANGLE, 2 * ANGLE)
    rate1_deg_s: real(1e-6, 100.0)
    rate2_deg_s: real(1e-6, 100.0)
    # After arriving, keep the axes moving at these rates until the next command (a dwell on the move).
    drift1_deg_s: real(-100.0, 100.0) = 0.0
    drift2_deg_s: real(-100.0, 100.0) = 0.0


@message("sim.hw_pose")
class HwPose(Message):
    """Encoder reading after a motion (or on a read)."""

    t: Finite
    axis1_enc_deg: Finite
    axis2_enc_deg: Finite
    moving: bool
    t_start: Finite = 0.0
    stopped: bool = False  # the motion was cut short by a stop


@message("sim.hw_empty")
class HwEmpty(Message):
    pass


@message("sim.hw_iq_request")
class HwIqRequest(Message):
    duration_s: real(1e-3, 3600.0)


@message("sim.hw_iq")
class HwIq(Message):
    t_start: Finite
    t_end: Finite
    sample_rate_hz: real(1.0, None)
    carrier_bin: integer(0, None)
    iq: blob(IQ_LEN)  # complex64 little-endian samples


@message("sim.load")
class SimLoad(Message):
    scenario: mapping(INPUT_MAP_BYTES)
    seed: integer(0, 2**32 - 1)


@message("sim.truth_query")
class TruthQuery(Message):
    t: UnixTime  # and within years of the sim's clock (sim_svc/world.py)


@message("sim.truth")
class Truth(Message):
    t: Finite
    target_x_deg: Finite
    target_y_deg: Finite
    target_el_deg: Finite
    beam_x_deg: Finite
    beam_y_deg: Finite
    error_deg: Finite
    gain: Finite


# --- agent ---------------------------------------------------------------------------

@message("agent.start")
class AgentStart(Message):
    scenario: mapping(INPUT_MAP_BYTES)
    policy: Str
    seed: integer(0, 2**32 - 1) | None = None  # default: the scenario's seed
    record_path: text(PATH_LEN) = ""
    session_id: text(MAX_SRC_LEN) = ""
    model: text(PATH_LEN) = ""  # learned policies: a model file or registry:NAME; default models/<policy>
    preempt: bool = False  # stop a running session first (else a running session refuses this start)
    # a directory on the SDR's host for the session's IQ as SigMF; default: the scenario's [agent] record_iq
    record_iq: text(PATH_LEN) = ""


@message("agent.model")
class AgentModel(Message):
    """Switch the running session's learned policy to another model, between steps."""

    model: text(PATH_LEN)  # a model file or directory, or registry:NAME (fetched from trainer_svc)


@message("trainer.model_query")
class ModelQuery(Message):
    name: Str


@message("trainer.models")
class ModelList(Message):
    models: listing(mapping())


@message("trainer.model")
class ModelBlob(Message):
    name: Str
    card: mapping(4 * MAX_MAP_BYTES)
    weights: blob(MAX_PAYLOAD_BYTES)  # bounded by the payload's own limit


@message("trainer.progress")
class TrainingProgress(Message):
    run: Str
    policy: Str
    timesteps: integer(0, None)
    total: integer(0, None)
    mae_deg: Finite | None = None
    max_deg: Finite | None = None
    mean_reward: Finite | None = None
    done: bool = False
    job_id: text() = ""  # a job's progress, from the worker that runs it; "" for a local run
    worker: Str = ""
    efficiency: real() | None = None  # the held-out evaluation's signal kept
    steps_per_s: real() | None = None  # training steps a second since the run (or attempt) began
    # The held-out evaluation's median over its episodes of each one's MAE, and how many of its episodes
    # lost their target (one lost episode can be most of mae_deg, the mean over every step).
    median_mae_deg: Finite | None = None
    lost: integer(0, None) | None = None
    episodes: integer(0, None) | None = None


# --- training workers and their jobs ----------------------------------------------------

JOB_STATES = tuple(j.value for j in JobState)
JOB_ENDS = tuple(j.value for j in (JobState.DONE, JobState.FAILED, JobState.CANCELLED))  # what a worker reports when a job ends on it
JOB_KINDS = ("train", "tune")
MAX_TIMESTEPS = 1_000_000_000


@message("trainer.job")
class TrainJob(Message):
    """A training job, as `beamlock train --remote` submits it to the trainer's job board."""

    policy: Literal[TRAINABLE]
    timesteps: integer(1, MAX_TIMESTEPS)
    seed: integer(0, 2**31 - 1) = 0
    eval_every: integer(1, MAX_TIMESTEPS) = 20_000  # steps between evaluations and checkpoints
    name: text(64) = ""  # the model's registry name (default: <policy>-<job id>)
    worker: text(MAX_SRC_LEN) = ""  # the worker to run it on (default: any idle one)
    command: text(NOTE_LEN) = ""  # the command line that submitted it, for the card
    # train: one model, registered; tune: trials of a shared Optuna study, `timesteps` each
    kind: Literal[JOB_KINDS] = "train"
    overrides: mapping() = {}  # train: hyperparameters (and an `env` map) over hyperparams.yaml's
    study: text(64) = ""  # tune: the study's name
    storage: text(256) = ""  # tune: the study server, grpc://HOST:PORT
    complete_trials: integer(0, 100_000) = 0  # tune: run trials until the study has this many complete
    prune_above: real(0.0, None) | None = None  # tune: also prune trials whose MAE exceeds it (deg)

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
    job_id: text(64)


# The evaluations a job's entry carries at most (the board thins a longer curve): with the board's
# 64 ended jobs and its running ones, trainer.jobs stays a few MiB, inside a payload's 16 MiB.
MAX_CURVE_POINTS = 1000


class CurvePoint(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A held-out evaluation of a job's model, after `timesteps` training steps (trainer.progress's)."""

    timesteps: integer(0, None)
    mae_deg: real(finite=False)
    max_deg: real(finite=False) | None = None
    efficiency: real(finite=False) | None = None
    steps_per_s: real(finite=False) | None = None
    median_mae_deg: real(finite=False) | None = None  # as trainer.progress's
    lost: integer(0, None) | None = None
    episodes: integer(0, None) | None = None


class JobEvent(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """What happened to a job when (`beamlock jobs --show`): started, lost, resumed or how it ended."""

    t: Finite
    event: text(32)
    worker: text(MAX_SRC_LEN) = ""
    reason: text(REASON_LEN) = ""
    resumed_from: integer(0, None) | None = msgspec.field(default=None, name="from")  # the steps it resumed at


class JobSummary(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """A job on the trainer's board, as trainer.jobs lists it."""

    job_id: text(64)
    policy: Str
    name: text(64)  # the registry name its model gets
    state: JobState
    worker: text(MAX_SRC_LEN)
    attempt: integer(1, None)
    submitted_t: Finite
    started_t: Finite
    ended_t: Finite | None
    reason: text(REASON_LEN)
    timesteps: integer(0, None)  # the last progress report's
    total: integer(0, None)
    checkpoint_timesteps: integer(0, None)
    resumed_from: listing(Int, 1000)  # each later attempt's starting timesteps
    curve: listing(CurvePoint, MAX_CURVE_POINTS)
    model: text(64)  # the registry name, once done
    events: listing(JobEvent, 10_000)


@message("trainer.jobs")
class JobList(Message):
    jobs: listing(JobSummary)

    def to_body(self) -> dict:
        return {"jobs": msgspec.to_builtins(self.jobs)}


@message("trainer.checkpoint")
class JobCheckpoint(Message):
    """A running job's checkpoint (the whole PPO model), kept by the board to resume the job on
    another worker if this one is lost."""

    job_id: text(64)
    attempt: integer(1, None)
    timesteps: integer(0, None)
    blob: blob(MAX_PAYLOAD_BYTES)  # the checkpoint's ppo.zip


@message("trainer.job_end")
class JobEnd(Message):
    """A worker's last word on a job: done (with the model to register), failed or cancelled."""

    job_id: text(64)
    attempt: integer(1, None)
    state: Literal[JOB_ENDS]
    reason: text(REASON_LEN) = ""
    card: mapping(4 * MAX_MAP_BYTES) = {}
    weights: blob(MAX_PAYLOAD_BYTES) = b""  # policy.pt, for a done job


@message("worker.run")
class WorkerRun(Message):
    """The board hands a job to one worker; a resumed job carries its last checkpoint."""

    job_id: text(64)
    attempt: integer(1, None)
    job: mapping()  # the trainer.job's fields
    checkpoint: blob(MAX_PAYLOAD_BYTES) = b""


@message("worker.state")
class WorkerState(Message):
    worker: text(MAX_SRC_LEN)
    host: Str
    device: Literal["cpu", "cuda"]
    cores: integer(1, None)
    busy: bool
    job_id: text(64) = ""
    timesteps: integer(0, None) = 0
    total: integer(0, None) = 0


@message("agent.step")
class AgentStep(Message):
    """One step of a session: what was commanded, measured, estimated, and the truth if known."""

    session_id: Str
    step: integer(0, None)
    phase: Literal[AGENT_PHASES]
    t: Finite
    scan_x_deg: listing(Finite)
    scan_y_deg: listing(Finite)
    scan_snr_db: listing(Finite)
    scan_radius_deg: Finite
    aim_cmd_x_deg: Finite
    aim_cmd_y_deg: Finite
    aim_x_deg: Finite
    aim_y_deg: Finite
    aim_snr_db: Finite
    est_x_deg: Finite
    est_y_deg: Finite
    true_x_deg: Finite | None = None
    true_y_deg: Finite | None = None
    error_deg: real() | None = None  # at the aim dwell; the mean over the step's dwells on the estimate
    scored: bool = False
    aim_dwells: integer(1, 16) = 1  # the step's dwells on the estimate: the aim, and those not scanned
    # The signal the step kept: the mean true beam gain over its scan and aim dwells (the session's
    # efficiency, step by step), where the truth is known.
    kept: real(0.0, 1.0) | None = None
    # The receiver's RFI quality of each scan dwell, and the lowest of the dwells on the estimate (sdr.snr
    # quality; below shared.physics.snr.QUALITY_MIN a dwell is left out of the trackers' fits).
    scan_quality: listing(real(0.0, 1.0)) = []
    aim_quality: real(0.0, 1.0) = 1.0


@message("agent.status")
class AgentStatus(Message):
    session_id: Str
    phase: Literal[AGENT_PHASES]
    policy: Str
    t: Finite
    step: Int
    error_deg: Finite | None
    snr_db: Finite | None
    message: text(QUOTING_LEN) = ""
    summary: mapping() = {}
    scenario: text() = ""  # the session's scenario name
    target: mapping() = {}  # the session's target spec (shared.physics.targets), for viewers

