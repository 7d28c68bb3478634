"""The page's control panel: session controls, readouts, the colour bar, the SNR map as an
image, live plots, training (workers, jobs, a learning curve, the registry's models) and the
services' liveliness."""

from __future__ import annotations

import threading

import numpy as np
from viser import uplot

from services.launcher import STACK
from viewer_svc import snr_map
from viewer_svc.control import POLICIES, Controller
from viewer_svc.geometry import ColourScale
from viewer_svc.model import Snapshot, alive_markdown, readouts, readouts_markdown
from viewer_svc.training import TrainingView

PLOT_PERIOD_S = 1.0
MAP_PERIOD_S = 2.0  # the SNR map image is drawn again at most this often (about 0.1 s a drawing)
NO_MODEL = "(no models)"


def _plot(gui, title: str, x_label: str, label: str, stroke: str):
    return gui.add_uplot(
        data=(np.zeros(1), np.zeros(1)),
        series=(uplot.Series(label=x_label), uplot.Series(label=label, stroke=stroke, width=1.5)),
        title=title, aspect=2.2,
        scales={"x": uplot.Scale(time=False, auto=True), "y": uplot.Scale(auto=True)},
        axes=(uplot.Axis(label=x_label), uplot.Axis(label=label)),
        legend=uplot.Legend(show=False))


class Panel:
    def __init__(self, server, controller: Controller, initial_target: str, colours: ColourScale,
                 utc_offset_h: float, policy: str = "fit", training: TrainingView | None = None,
                 beamwidth_deg: float = 2.0, map_half_deg: float = 3.0):
        gui = server.gui
        self.controller = controller
        self.colours = colours
        self.training = training or TrainingView()
        self.beamwidth_deg = beamwidth_deg
        self.map_half_deg = map_half_deg
        self.utc_offset_h = utc_offset_h
        self._lock = threading.Lock()
        self._notice = ("", True)
        self._shown: dict[str, object] = {}
        gui.configure_theme(show_share_button=False, control_width="large", show_logo=False)
        gui.main_panel.dock_right()
        with gui.add_folder("Session"):
            self.target = gui.add_dropdown("Target", tuple(controller.options), initial_value=initial_target,
                                           hint="choosing a target starts tracking it")
            self.policy = gui.add_dropdown("Policy", POLICIES, initial_value=policy)
            self.start = gui.add_button("Start", color="green", hint="(re)start tracking the target")
            self.stop = gui.add_button("Stop", color="red", hint="stop the agent's session")
            self.stow = gui.add_button("Stow", color="gray", hint="stop the session and stow the dish")
            self.notice_md = gui.add_markdown("")
        with gui.add_folder("Readouts"):
            self.readouts_md = gui.add_markdown("")
        with gui.add_folder("SNR map colours"):
            self.bar = gui.add_image(colours.bar(), label="SNR")
            self.bar_md = gui.add_markdown("")
            gui.add_markdown("**red**: the target's true direction (simulation) · **orange**: its ephemeris "
                             "direction and the next hour's track · **blue**: the beam and aim · **white**: "
                             "this step's scan points · the board on the ground: each dwell's X, Y offset "
                             "from the target, with the beam's half-power circle around the aim")
        with gui.add_folder("SNR map"):
            self.map_image = gui.add_image(self._map(None), label="SNR over the X-Y offsets from the target")
        with gui.add_folder("Live plots"):
            self.snr_plot = _plot(gui, "aim SNR (dB)", "hours", "SNR (dB)", "#1f77b4")
            self.err_plot = _plot(gui, "pointing error (deg)", "hours", "error (deg)", "#d62728")
        with gui.add_folder("Training"):
            self.training_md = gui.add_markdown("")
            self.curve_plot = _plot(gui, "learning curve: held-out MAE (deg)", "training steps", "MAE (deg)",
                                    "#2ca02c")
            self.curve_md = gui.add_markdown("")
            self.model = gui.add_dropdown("Model", (NO_MODEL,), hint="a model of the trainer's registry")
            self.use = gui.add_button("Use model", color="blue",
                                      hint="put the model on the running session, between steps")
        with gui.add_folder("Services"):
            self.alive_md = gui.add_markdown("")
        self.start.on_click(lambda _: controller.start(self.target.value, self.policy.value))
        self.stop.on_click(lambda _: controller.stop())
        self.stow.on_click(lambda _: controller.stow())
        self.target.on_update(lambda _: controller.start(self.target.value, self.policy.value))
        self.use.on_click(lambda _: self.model.value != NO_MODEL and controller.use_model(self.model.value))
        self._plot_seen = -1
        self._plot_t = 0.0
        self._map_seen = -1
        self._map_t = -MAP_PERIOD_S
        self._training_seen = -1

    def _map(self, snap: Snapshot | None) -> np.ndarray:
        values = None if snap is None else snr_map.grid(snap.dwell_dx, snap.dwell_dy, snap.dwell_snr, self.map_half_deg)
        n = 0 if snap is None else int(snap.dwell_snr.size)
        return snr_map.render(values, self.map_half_deg, self.colours.lo, self.colours.hi, self.beamwidth_deg, n)

    def notify(self, text: str, ok: bool) -> None:
        """A command's outcome (called from the controller's worker)."""
        with self._lock:
            self._notice = (text, ok)

    def _set(self, handle, key: str, value) -> None:
        if self._shown.get(key) != value:
            self._shown[key] = value
            handle.content = value

    def update(self, snap: Snapshot, now: float) -> None:
        with self._lock:
            text, ok = self._notice
        self._set(self.notice_md, "notice", f"**{'OK' if ok else 'REJECTED'}** {text}" if text else "")
        self._set(self.readouts_md, "readouts", readouts_markdown(readouts(snap, self.utc_offset_h)))
        self._set(self.bar_md, "bar", f"{self.colours.lo:g} dB (left) to {self.colours.hi:g} dB (right); "
                                      f"{snap.dwell_snr.size} dwells")
        self._set(self.alive_md, "alive", alive_markdown(snap.alive, STACK))
        if snap.plot_version != self._plot_seen and now - self._plot_t >= PLOT_PERIOD_S and snap.plot_t_h.size:
            self._plot_seen, self._plot_t = snap.plot_version, now
            t = snap.plot_t_h
            self.snr_plot.data = (t, snap.plot_snr)
            ok_err = np.isfinite(snap.plot_err)
            if ok_err.any():
                self.err_plot.data = (t[ok_err], snap.plot_err[ok_err])
        if snap.map_version != self._map_seen and now - self._map_t >= MAP_PERIOD_S:
            self._map_seen, self._map_t = snap.map_version, now
            self.map_image.image = self._map(snap)
        self._update_training()

    def _update_training(self) -> None:
        tv = self.training
        if tv.version == self._training_seen:
            return
        self._training_seen = tv.version
        self._set(self.training_md, "training", tv.markdown())
        names = tuple(tv.model_names()) or (NO_MODEL,)
        if tuple(self.model.options) != names:
            self.model.options = names
        job = tv.shown_job()
        if job is not None:
            x, mae, what = tv.curve(job)
            if x.size:
                self.curve_plot.data = (x, mae)
            self._set(self.curve_md, "curve", f"job **{job}**: {x.size} held-out evaluations; x: {what}")
