"""A pointing model learned while tracking, kept in a file and used by every session after.

`[agent] pointing_model = "NAME.json"` (shared/scenario.py) names the file, in the agent's sessions
folder.  A session with it on:

- aims through the model: :class:`CorrectedTelescope` wraps the session's Telescope
  (agent_svc/session.py) and its `ephemeris(t)` is the direction the mount must be commanded to
  (the encoder frame) for the beam to point at the ephemeris, by the model fitted so far.  So
  program tracking, and every policy's first aim and ephemeris, are corrected;
- measures the model: at each scored TRACK step a closed-loop tracker has the target on the beam's
  peak, and its aim (the policy's estimate of the target at the aim dwell, in the encoder frame)
  minus the tracker's ephemeris at that time is the offset the model must give there
  (:meth:`PointingLearner.on_step`).  The raw ephemeris, not the corrected one: each sample is the
  whole offset, whatever model was in use when it was taken;
- refits at the end (:meth:`PointingLearner.finish`): all the file's samples, least squares
  (shared/physics/pointing_fit.py), the terms the samples determine so far; the file is then replaced
  whole (written beside it, then renamed), so the model accumulates over sessions and a crash
  never leaves half a file.

The aim, not Policy.estimate(), is the sample: `fit`'s estimate is the filter's at the middle of
the scans, seven seconds before the aim dwell, and a sidereal source moves 0.03 deg in that time;
the aim is every policy's estimate for the aim dwell's middle, which is the step's time.

`program` (open loop) measures nothing: its aim is the model itself.  Nor does a session with
only a start position ([agent] knowledge = "start"), whose target has no ephemeris to compare.
A missing file is a fresh model; a file that is not one is a PointingFileError (one line), found
before the session starts.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

from agent_svc.session import Arrival, Ephemeris, Measurement, StepInterrupted, Telescope, TrackingStopped
from shared.atomic import replace_atomically
from shared.config import ConfigError
from shared.protocol.messages import AgentStep
from shared.physics.mount_geometry import geometry_of
from shared.physics.pointing_fit import (PointingDataError, PointingFit, PointingSamples, fit_determined)
from shared.physics.pointing_model import (PointingModel, PointingModelError, axis_difference, check_terms,
                                   sky_to_axes)
from shared.scenario import Scenario

log = logging.getLogger(__name__)

FORMAT = "beamlock.pointing-model"
VERSION = 1
OPEN_LOOP = ("program",)  # policies whose aim is the ephemeris: their steps measure nothing
SETTLE_STEPS = 10         # TRACK steps after acquisition left out, while the tracker's filter settles
MAX_FILE_BYTES = 64 * 1024 * 1024
MAX_SESSIONS = 1000       # the sessions the file remembers (its samples are capped by pointing_fit.MAX_SAMPLES)


class PointingFileError(ConfigError):
    """A pointing-model file that cannot be used or written; one line, naming the file."""


@dataclass
class PointingFile:
    """What the file holds: the samples, the terms to fit (None: all), the last fit, the sessions."""

    path: Path
    samples: PointingSamples
    terms: tuple[str, ...] | None = None
    fit: PointingFit | None = None
    left_out: tuple[str, ...] = ()
    sessions: list[dict] = field(default_factory=list)

    @property
    def geometry(self) -> str:
        return self.samples.geometry

    def model(self) -> PointingModel:
        return self.fit.model() if self.fit else PointingModel(self.geometry)

    def to_dict(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "geometry": self.geometry,
                "terms": list(self.terms) if self.terms else None,
                "fit": self.fit.to_dict() if self.fit else None, "left_out": list(self.left_out),
                "sessions": list(self.sessions), "samples": self.samples.to_dict()}


def load(path: str | Path, geometry: str | None = None) -> PointingFile:
    """The file at `path` for a mount of `geometry` (None: whatever the file says); a fresh one if
    there is none (with a geometry to give it)."""
    p = Path(path)
    if not p.exists():
        if geometry is None:
            raise PointingFileError(f"{p}: no such pointing-model file")
        return PointingFile(p, PointingSamples(geometry))
    try:
        if p.stat().st_size > MAX_FILE_BYTES:
            raise PointingFileError(f"{p}: a pointing-model file of {p.stat().st_size} bytes is more than the "
                                    f"{MAX_FILE_BYTES} allowed")
        raw = json.loads(p.read_text())
    except OSError as exc:
        raise PointingFileError(f"{p}: cannot read the pointing-model file: {exc.strerror or exc}") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise PointingFileError(f"{p}: not a pointing-model file (not JSON: {exc})") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise PointingFileError(f"{p}: not a pointing-model file (no \"format\": \"{FORMAT}\")")
    if raw.get("version") != VERSION:
        raise PointingFileError(f"{p}: pointing-model file version {str(raw.get('version'))[:20]!r}; "
                                f"this beamlock reads version {VERSION}")
    if geometry is None:
        if raw.get("geometry") not in ("xy", "azel"):
            raise PointingFileError(f"{p}: a damaged pointing-model file: its geometry "
                                    f"{str(raw.get('geometry'))[:20]!r} is neither 'xy' nor 'azel'")
        geometry = raw["geometry"]
    if raw.get("geometry") != geometry:
        raise PointingFileError(f"{p}: the pointing model is of a {str(raw.get('geometry'))[:20]!r} mount, and "
                                f"this one is {geometry!r} ([mount] geometry): use another file")
    try:
        samples = PointingSamples.from_dict(raw.get("samples"))
        if samples.geometry != geometry:
            raise PointingDataError(f"samples of a {samples.geometry} mount")
        terms = raw.get("terms")
        if terms is not None:
            if not isinstance(terms, list) or not all(isinstance(t, str) for t in terms):
                raise PointingDataError("terms must be a list of term names, or null for all")
            terms = check_terms(geometry, terms)
        fit = PointingFit.from_dict(raw["fit"]) if raw.get("fit") is not None else None
        if fit is not None and fit.geometry != geometry:
            raise PointingDataError(f"a fit of a {fit.geometry} mount")
        sessions = raw.get("sessions", [])
        left_out = raw.get("left_out", [])
        if not isinstance(sessions, list) or not all(isinstance(s, dict) for s in sessions):
            raise PointingDataError("sessions must be a list of maps")
        if not isinstance(left_out, list) or not all(isinstance(t, str) for t in left_out):
            raise PointingDataError("left_out must be a list of term names")
    except (PointingDataError, PointingModelError) as exc:
        raise PointingFileError(f"{p}: a damaged pointing-model file: {exc}") from None
    return PointingFile(p, samples, terms, fit, tuple(left_out), sessions)


def save(pf: PointingFile) -> None:
    """Replace the file whole: written beside it, synced, renamed over it."""
    p = pf.path
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        text = json.dumps(pf.to_dict(), separators=(",", ":"))
        replace_atomically(p, lambda tmp: tmp.write_text(text), durable=True)
    except OSError as exc:
        raise PointingFileError(f"{p}: cannot write the pointing-model file: {exc.strerror or exc}") from None


class CorrectedTelescope:
    """A session's Telescope whose ephemeris is corrected by the pointing model; everything else
    (and any other attribute of the telescope it wraps: the bus telescope's outages, stop_mount,
    close) is the wrapped telescope's."""

    def __init__(self, inner: Telescope, model: PointingModel):
        self.inner = inner
        self.model = model

    def goto(self, x_deg: float, y_deg: float, rate: tuple[float, float] | None = None,
             near_az_deg: float | None = None) -> Arrival:
        return self.inner.goto(x_deg, y_deg, rate, near_az_deg)

    def dwell(self, duration_s: float, label: str) -> Measurement:
        return self.inner.dwell(duration_s, label)

    def stow(self) -> None:
        self.inner.stow()

    def raw_ephemeris(self, t: float) -> Ephemeris:
        return self.inner.ephemeris(t)

    def ephemeris(self, t: float) -> Ephemeris:
        e = self.inner.ephemeris(t)
        if self.model.is_zero:
            return e
        x, y = self.model.command_for(e.x_deg, e.y_deg)
        return Ephemeris(x, y, e.el_deg, e.above_limit)  # the elevation is the target's own

    def truth(self, t: float):
        return self.inner.truth(t)

    def __getattr__(self, name):
        return getattr(self.inner, name)


class PointingLearner:
    """One session's use of a pointing-model file: correct its telescope, sample its steps, refit."""

    def __init__(self, path: str | Path, scenario: Scenario, policy: str, session_id: str = "",
                 settle_steps: int = SETTLE_STEPS):
        self.geometry = geometry_of(scenario.config.mount).name
        self.file = load(path, self.geometry)
        self.model = self.file.model()
        # The samples' session key: the id, made unique (in-process runs may all be "inprocess"), since
        # the fit's error estimate takes consecutive samples of one key as one track.
        seen, key, k = set(self.file.samples.session), session_id or "session", 1
        while key in seen:
            key, k = f"{session_id or 'session'}#{k}", k + 1
        self.session_id = key
        self.policy = policy
        self.scenario = scenario.name
        self.learns = policy not in OPEN_LOOP and scenario.agent.knowledge == "ephemeris"
        self.settle_steps = settle_steps
        self.tracked = 0
        self.taken = PointingSamples(self.geometry)  # this session's, added to the file's at the end
        self.telescope: CorrectedTelescope | None = None

    @classmethod
    def for_scenario(cls, scenario: Scenario, sessions_dir: str | Path, policy: str,
                     session_id: str = "") -> "PointingLearner | None":
        """The learner of `[agent] pointing_model` (in `sessions_dir`), or None when it is off."""
        name = scenario.agent.pointing_model
        return cls(Path(sessions_dir) / name, scenario, policy, session_id) if name else None

    def wrap(self, telescope: Telescope) -> CorrectedTelescope:
        self.telescope = CorrectedTelescope(telescope, self.model)
        return self.telescope

    def on_step(self, step: AgentStep) -> None:
        """Take the step's offset, if it is a settled, scored TRACK step of a closed-loop tracker."""
        if not (self.learns and step.phase == "TRACK" and step.scored and self.telescope is not None):
            return
        self.tracked += 1
        if self.tracked <= self.settle_steps:
            return
        try:
            eph = self.telescope.raw_ephemeris(step.t)
        except TrackingStopped as exc:  # (ServiceLost too) the session meets it at its next call
            log.info("pointing model: step %d not sampled: %s", step.step, exc)
            return
        except StepInterrupted:  # the ephemeris was away and is back: this step's dwells were done
            return
        a1, a2 = sky_to_axes(self.geometry, step.aim_cmd_x_deg, step.aim_cmd_y_deg)
        e1, e2 = sky_to_axes(self.geometry, eph.x_deg, eph.y_deg)
        d1, d2 = axis_difference(self.geometry, e1, e2, a1, a2)
        self.taken.add(a1, a2, d1, d2, step.t, self.session_id)

    def finish(self) -> str:
        """Add this session's samples to the file, refit on all of them and write it; one line
        saying what.  The file is read again first, so a session that ended meanwhile (a preempted
        one) keeps its samples."""
        n = len(self.taken)
        if not n:
            return f"pointing model {self.file.path.name}: no samples from this session" + (
                "" if self.learns else f" ({self.policy} is open loop)" if self.policy in OPEN_LOOP
                else " (no ephemeris: knowledge = start)")
        pf = load(self.file.path, self.geometry)
        for row in zip(self.taken.axis1_deg, self.taken.axis2_deg, self.taken.d1_deg, self.taken.d2_deg,
                       self.taken.t, self.taken.session):
            pf.samples.add(*row)
        pf.fit, pf.left_out = fit_determined(pf.samples, pf.terms)
        pf.sessions.append({"session_id": self.session_id, "scenario": self.scenario, "policy": self.policy,
                            "samples": n, "ended": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")})
        del pf.sessions[:-MAX_SESSIONS]
        save(pf)
        self.file = pf
        return describe(pf, f"{n} from this session")


def describe(pf: PointingFile, note: str = "") -> str:
    """One line: how many samples, the fitted terms with their errors, what was left out."""
    head = f"pointing model {pf.path.name}: {len(pf.samples)} samples from {len(pf.samples.sessions)} session(s)"
    if note:
        head += f" ({note})"
    if pf.fit is None:
        return head + "; no term determined yet"
    f = pf.fit
    terms = ", ".join(f"{t} {f.coefficients[t]:+.4f} +- {f.std_errors[t]:.4f}" for t in f.terms)
    out = f"{head}; {terms} deg; rms {f.rms_deg:.4f} deg"
    if pf.left_out:
        out += f"; not yet determined: {', '.join(pf.left_out)}"
    return out
