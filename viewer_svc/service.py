"""viewer_svc on the bus: subscribes to the mount's state and the agent's steps and status,
follows the services' liveliness, asks the ephemeris for the track ahead, and draws it all
on a viser page at a fixed rate."""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time

import numpy as np

from services.bus import BusError, Worker
from services.runtime import ServiceRuntime
from shared.config import to_dict
from shared.protocol.messages import AgentStatus, Position, PositionQuery, ServiceState, TrainingProgress
from shared.scenario import load_scenario
from shared.protocol.schema import SchemaError
from viewer_svc.control import Controller, initial_target, load_targets
from viewer_svc.geometry import ColourScale
from viewer_svc.model import ViewerModel
from viewer_svc.panel import Panel
from viewer_svc.scene import Scene
from viewer_svc.training import TrainingView

log = logging.getLogger(__name__)
TRACK_HORIZON_S = 3600.0  # the predicted track: the ephemeris for the next hour
TRACK_POINTS = 61
TRACK_RETRY_S = 10.0  # after the ephemeris failed to answer, wait this long (wall time) before asking again
TRAINING_POLL_S = 2.0  # how often the page asks the board, the workers and the registry



@contextlib.contextmanager
def _quiet():
    """What viser prints on stdout (rich panels: its address, its stop), kept out of the service's log."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


class ViewerService:
    def __init__(self, rt: ServiceRuntime, config, scenario_path: str, host: str, port: int, rate_hz: float,
                 environment_map: bool = False, targets_path: str | None = None):
        import viser

        self.rt = rt
        self.base = load_scenario(scenario_path)
        extra = load_targets(targets_path, self.base.config.site) if targets_path else {}
        self.model = ViewerModel()
        self.period = 1.0 / max(rate_hz, 0.1)
        with _quiet():  # viser 1.1 prints its own address panel whatever `verbose` says; ours is logged below
            self.server = viser.ViserServer(host=host, port=port, label="beamlock", verbose=False)
        self.host = host
        self.port = self.server.get_port()
        # The default environment map costs software renderers seconds per frame; plain lights do not.
        self.server.scene.configure_environment_map(hdri="warehouse" if environment_map else None)
        self.colours = ColourScale()
        beamwidth = self.base.config.sim.beamwidth_deg
        board_half = max(3.0, 1.5 * beamwidth)
        self.scene = Scene(self.server, beamwidth, self.colours, board_half_deg=board_half)
        self.controller = Controller(rt.bus, self.base, self._notify, extra_targets=extra)
        self.training = TrainingView()
        self.panel = Panel(self.server, self.controller, initial_target(self.base), self.colours,
                           self.base.config.site.utc_offset_hours, training=self.training, beamwidth_deg=beamwidth,
                           map_half_deg=board_half)
        self.eph_worker = Worker("viewer-ephemeris")
        self._track_pending = threading.Event()
        self._track_failed_at = -float("inf")
        self._stop = threading.Event()
        k, bus = rt.keys, rt.bus
        bus.subscribe(k.tm("mount", "state"), lambda key, env, m: self.model.on_mount(m), rt.worker)
        bus.subscribe(k.tm("agent", "step"), lambda key, env, m: self.model.on_step(m), rt.worker)
        bus.subscribe(k.tm("agent", "status"), self._on_status, rt.worker)
        bus.watch_liveliness(k.alive_all(), lambda parts, alive: self.model.on_alive(parts.service, parts.name, alive),
                             rt.worker)
        bus.subscribe(k.tm("trainer", "progress"), lambda key, env, m: self.training.on_progress(m), rt.worker)
        self._training_thread = threading.Thread(target=self._training_loop, name="viewer-training-poll",
                                                 daemon=True)
        self._prime()
        self._thread = threading.Thread(target=self._render_loop, name="viewer-render", daemon=True)
        self._thread.start()
        self._training_thread.start()
        log.info("viewer on %s (%.3g Hz)", self.url, rate_hz)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    # --- inputs ------------------------------------------------------------------------------
    def _notify(self, text: str, ok: bool) -> None:
        self.panel.notify(text, ok)

    def _on_status(self, key, env, msg: AgentStatus) -> None:
        if self.model.on_status(msg):
            self._request_track()

    def _prime(self) -> None:
        """What is already there when the viewer starts: the agent's current session, if any."""
        def ask():
            try:
                reply = self.rt.bus.request(self.rt.keys.state("agent"), timeout=3.0)
                if isinstance(reply, ServiceState) and reply.state.get("session_id"):
                    current = {k: v for k, v in reply.state.items() if k != "ended"}  # the past sessions' aside
                    self._on_status(None, None, AgentStatus(**current))
            except (BusError, SchemaError, TypeError) as exc:
                log.info("no agent session to show yet (%s)", exc)
        self.eph_worker.submit(ask)

    def _request_track(self, retry: bool = False) -> None:
        if self._track_pending.is_set() or (retry and time.monotonic() - self._track_failed_at < TRACK_RETRY_S):
            return
        self._track_pending.set()
        self.eph_worker.submit(self._fetch_track)

    def _fetch_track(self) -> None:
        try:
            with self.model.lock:
                target, t = dict(self.model.target), self.model.sim_time()
            if not target or t is None:
                return
            times = list(np.linspace(t, t + TRACK_HORIZON_S, TRACK_POINTS))
            pos = self.rt.bus.request(self.rt.keys.query("ephemeris", "position"),
                                      PositionQuery(target=target, times=times,
                                                    site=to_dict(self.base.config.site)), timeout=10.0)
            if isinstance(pos, Position):
                self.model.on_track(target, pos)
            else:
                self._track_failed_at = time.monotonic()
                log.warning("ephemeris: %s", getattr(pos, "reason", pos))
        except BusError as exc:
            self._track_failed_at = time.monotonic()
            log.warning("no predicted track: %s", exc)
        finally:
            self._track_pending.clear()

    def _training_loop(self) -> None:
        """The workers, the jobs and the models, every TRAINING_POLL_S (each ask bounded by its timeout)."""
        from services import training
        from services.control import ClientError

        while not self._stop.wait(TRAINING_POLL_S):
            try:
                workers = training.workers(self.rt.bus, wait_s=1.0)
                jobs = training.jobs(self.rt.bus)
                models = training.models(self.rt.bus)
            except (ClientError, BusError, SchemaError) as exc:  # no trainer on this site: nothing to show
                log.debug("no training listing: %s", exc)
                continue
            self.training.on_listing(workers, jobs, models)

    # --- output ------------------------------------------------------------------------------
    def _render_loop(self) -> None:
        while not self._stop.wait(self.period):
            try:
                if self.model.track_needs_refresh(TRACK_HORIZON_S):
                    self._request_track(retry=True)
                snap = self.model.snapshot()
                with self.server.atomic():
                    self.scene.update(snap)
                    self.panel.update(snap, time.monotonic())
            except Exception:  # a drawing bug must not end the page
                log.exception("viewer frame failed")

    def state(self) -> dict:
        return {"url": self.url, "host": self.host, "port": self.port,
                "clients": len(self.server.get_clients()), "session_id": self.model.session_id,
                "scenario": self.base.name}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._training_thread.join(2.0)
        self.controller.close()
        self.eph_worker.close()
        with _quiet():  # and "(viser) Server stopped"
            self.server.stop()


def build(rt: ServiceRuntime, config) -> ViewerService:
    a = rt.args
    return ViewerService(rt, config, a.scenario, a.host, a.http_port, a.rate, a.environment_map,
                         a.targets or None)
