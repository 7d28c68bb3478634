"""What the viewer knows, built from bus messages: a small typed core with no network and no
viser, so the page's content is unit-tested on its own.

Messages arrive on the service's worker thread and the page is drawn from a
:meth:`ViewerModel.snapshot` on the render thread; one lock keeps the two apart.
Version counters let the renderer skip what did not change since its last frame.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from shared.physics.snr import QUALITY_MIN
from shared.protocol.messages import AgentStatus, AgentStep, MountState, Position

MAX_DWELLS = 20_000  # a 24 h session at the paper's timing is ~25,000 dwells; the oldest go first
MAX_PLOT_POINTS = 4_000


def _nan(v) -> float:
    return float("nan") if v is None else float(v)


@dataclass
class Snapshot:
    """One frame's worth of state, copied out under the lock."""

    mount: MountState | None
    status: AgentStatus | None
    step: AgentStep | None
    map_version: int
    dwell_x: np.ndarray
    dwell_y: np.ndarray
    dwell_snr: np.ndarray
    dwell_dx: np.ndarray
    dwell_dy: np.ndarray
    dwell_doubted: np.ndarray  # bool: the receiver's RFI flags gave the dwell a quality the trackers leave out
    plot_version: int
    plot_t_h: np.ndarray
    plot_snr: np.ndarray
    plot_err: np.ndarray
    track_version: int
    track_x: np.ndarray
    track_y: np.ndarray
    ephemeris_xy: tuple[float, float] | None
    alive: dict[str, list[str]]
    sim_t: float | None
    target_name: str


@dataclass
class ViewerModel:
    lock: threading.Lock = field(default_factory=threading.Lock)
    mount: MountState | None = None
    status: AgentStatus | None = None
    step: AgentStep | None = None
    session_id: str = ""
    target: dict = field(default_factory=dict)
    map_version: int = 0
    plot_version: int = 0
    track_version: int = 0
    _x: list = field(default_factory=list)
    _y: list = field(default_factory=list)
    _snr: list = field(default_factory=list)
    _dx: list = field(default_factory=list)
    _dy: list = field(default_factory=list)
    _doubted: list = field(default_factory=list)
    _pt: list = field(default_factory=list)
    _psnr: list = field(default_factory=list)
    _perr: list = field(default_factory=list)
    _t0: float | None = None
    _track_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _track_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _track_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    _alive: dict = field(default_factory=dict)
    # The lists as arrays, rebuilt only when their version moved: a frame that changes nothing
    # copies nothing (the map holds up to MAX_DWELLS points).
    _map_arrays: tuple = (-1, ())
    _plot_arrays: tuple = (-1, ())

    # --- ingest (worker thread) ------------------------------------------------------------
    def on_mount(self, msg: MountState) -> None:
        with self.lock:
            self.mount = msg

    def _new_session(self, session_id: str) -> None:
        """A different session: its map, plots and track start empty."""
        self.session_id = session_id
        self.step = None
        self._t0 = None
        for lst in (self._x, self._y, self._snr, self._dx, self._dy, self._doubted, self._pt, self._psnr, self._perr):
            lst.clear()
        self._track_t = self._track_x = self._track_y = np.zeros(0)
        self.map_version += 1
        self.plot_version += 1
        self.track_version += 1

    def on_status(self, msg: AgentStatus) -> bool:
        """Returns True when the session's target changed (the predicted track must be fetched)."""
        with self.lock:
            if msg.session_id and msg.session_id != self.session_id:
                self._new_session(msg.session_id)
            self.status = msg
            if msg.target and msg.target != self.target:
                self.target = dict(msg.target)
                return True
            return False

    def on_step(self, msg: AgentStep) -> None:
        with self.lock:
            if msg.session_id != self.session_id:
                self._new_session(msg.session_id)
            self.step = msg
            # The map around the target: each dwell's offset from where the target was at that step.
            ref_x, ref_y = reference_xy(msg)
            xs = [*msg.scan_x_deg, msg.aim_x_deg]
            ys = [*msg.scan_y_deg, msg.aim_y_deg]
            snrs = [*msg.scan_snr_db, msg.aim_snr_db]
            quality = [*msg.scan_quality, *[1.0] * (len(msg.scan_snr_db) - len(msg.scan_quality)), msg.aim_quality]
            for x, y, s, q in zip(xs, ys, snrs, quality):
                if not (math.isfinite(x) and math.isfinite(y)):
                    continue
                self._x.append(x)
                self._y.append(y)
                self._snr.append(s)
                self._dx.append(x - ref_x)
                self._dy.append(y - ref_y)
                self._doubted.append(q < QUALITY_MIN)
            if len(self._x) > MAX_DWELLS:
                cut = len(self._x) - MAX_DWELLS
                for lst in (self._x, self._y, self._snr, self._dx, self._dy, self._doubted):
                    del lst[:cut]
            self.map_version += 1
            if msg.phase == "PARKED":
                return
            if self._t0 is None:
                self._t0 = msg.t
            self._pt.append((msg.t - self._t0) / 3600.0)
            self._psnr.append(msg.aim_snr_db)
            self._perr.append(_nan(msg.error_deg))
            if len(self._pt) > MAX_PLOT_POINTS:
                for lst in (self._pt, self._psnr, self._perr):
                    del lst[: len(lst) - MAX_PLOT_POINTS]
            self.plot_version += 1

    def on_track(self, target: dict, pos: Position) -> None:
        """The ephemeris' positions of `target` ahead of now (ignored if the target moved on)."""
        with self.lock:
            if target != self.target:
                return
            up = np.asarray(pos.above_limit, bool)
            self._track_t = np.asarray(pos.times, float)
            self._track_x = np.where(up, np.asarray(pos.x_deg, float), np.nan)
            self._track_y = np.where(up, np.asarray(pos.y_deg, float), np.nan)
            self.track_version += 1

    def on_alive(self, service: str, instance: str, alive: bool) -> None:
        with self.lock:
            inst = self._alive.setdefault(service, set())
            (inst.add if alive else inst.discard)(instance)

    # --- read (render thread) --------------------------------------------------------------
    def sim_time(self) -> float | None:
        """The session's time: its latest step or status; the mount's clock when no session is known.

        The mount's clock alone is not used during a session: after a new scenario is loaded its
        last message may still carry the previous session's (later) time.
        """
        times = [t for t in (self.step.t if self.step else None, self.status.t if self.status else None)
                 if t is not None]
        if times:
            return max(times)
        return self.mount.hw_t if self.mount is not None else None

    def track_needs_refresh(self, horizon_s: float) -> bool:
        """The predicted track runs out within half its horizon of the current time."""
        with self.lock:
            t = self.sim_time()
            if not self.target or t is None:
                return False
            return self._track_t.size == 0 or self._track_t[-1] - t < horizon_s / 2

    def snapshot(self) -> Snapshot:
        with self.lock:
            t = self.sim_time()
            eph = None
            if self._track_t.size >= 2 and t is not None and self._track_t[0] <= t <= self._track_t[-1]:
                ex = float(np.interp(t, self._track_t, self._track_x))
                ey = float(np.interp(t, self._track_t, self._track_y))
                eph = (ex, ey) if math.isfinite(ex) and math.isfinite(ey) else None
            ahead = self._track_t >= (t if t is not None else -math.inf)
            if self._map_arrays[0] != self.map_version:
                self._map_arrays = (self.map_version, (*_frozen(self._x, self._y, self._snr, self._dx, self._dy),
                                                       _frozen(self._doubted, dtype=bool)[0]))
            if self._plot_arrays[0] != self.plot_version:
                self._plot_arrays = (self.plot_version, _frozen(self._pt, self._psnr, self._perr))
            x, y, snr, dx, dy, doubted = self._map_arrays[1]
            pt, psnr, perr = self._plot_arrays[1]
            return Snapshot(
                mount=self.mount, status=self.status, step=self.step, map_version=self.map_version,
                dwell_x=x, dwell_y=y, dwell_snr=snr, dwell_dx=dx, dwell_dy=dy, dwell_doubted=doubted,
                plot_version=self.plot_version,
                plot_t_h=pt, plot_snr=psnr, plot_err=perr,
                track_version=self.track_version, track_x=self._track_x[ahead], track_y=self._track_y[ahead],
                ephemeris_xy=eph, alive={k: sorted(v) for k, v in self._alive.items() if v},
                sim_t=t, target_name=target_label(self.target))


def reference_xy(step: AgentStep) -> tuple[float, float]:
    """Where the target was at a step: the truth in simulation, else the tracker's own estimate."""
    if step.true_x_deg is not None and step.true_y_deg is not None:
        return step.true_x_deg, step.true_y_deg
    return step.est_x_deg, step.est_y_deg


def _frozen(*lists: list, dtype=float) -> tuple[np.ndarray, ...]:
    """Read-only arrays: snapshots share them until the next change."""
    out = tuple(np.array(v, dtype) for v in lists)
    for a in out:
        a.flags.writeable = False
    return out


def target_label(spec: dict) -> str:
    if not spec:
        return ""
    kind = spec.get("kind", "")
    if kind == "catalog":
        return str(spec.get("name", ""))
    if kind == "tle":
        return str(spec.get("name") or "TLE")
    return str(spec.get("name") or kind.replace("_", " "))


def _fmt(v, fmt: str, unit: str = "") -> str:
    return "–" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt) + unit


def readouts(s: Snapshot, utc_offset_h: float) -> dict[str, str]:
    """The numeric readouts as (label, text) pairs, in display order."""
    m, st, step = s.mount, s.status, s.step
    if s.sim_t is not None:
        sign = "+" if utc_offset_h >= 0 else "-"
        when = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(s.sim_t + utc_offset_h * 3600)) + \
            f" UTC{sign}{abs(utc_offset_h):g}"
    else:
        when = "–"
    error = step.error_deg if step is not None else (st.error_deg if st else None)
    snr = step.aim_snr_db if step is not None else (st.snr_db if st else None)
    agent = "–"
    if st is not None:
        agent = f"{st.phase} ({st.policy or '–'}), step {st.step}" + (f": {st.message}" if st.message else "")
    return {
        "time": when,
        "target": s.target_name or "–",
        "mount": f"{m.state}" + (f" ({m.reason})" if m and m.reason else "") if m else "–",
        "agent": agent,
        "X / Y": f"{_fmt(m.measured_x_deg, '.3f', '°') if m else '–'} / {_fmt(m.measured_y_deg, '.3f', '°') if m else '–'}",
        "Az / El": f"{_fmt(m.measured_az_deg, '.3f', '°') if m else '–'} / "
                   f"{_fmt(m.measured_el_deg, '.3f', '°') if m else '–'}",
        "SNR": _fmt(snr, ".2f", " dB"),
        "pointing error": _fmt(error, ".4f", "°"),
    }


def readouts_markdown(values: dict[str, str]) -> str:
    return "| | |\n|---|---|\n" + "\n".join(f"| **{k}** | {v} |" for k, v in values.items())


def alive_markdown(alive: dict[str, list[str]], expected: tuple[str, ...]) -> str:
    lines = []
    for svc in sorted(set(expected) | set(alive)):
        inst = alive.get(svc, [])
        lines.append(f"- **{svc}**: " + (f"alive ({', '.join(inst)})" if inst else "**NOT ALIVE**"))
    return "\n".join(lines)

