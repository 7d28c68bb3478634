"""sim_svc on the bus: the hardware links of the mount's and the SDR's sim drivers,
the truth queryable, and scenario loading."""

from __future__ import annotations

import logging

import numpy as np

from services.bus import Worker
from services.runtime import ServiceRuntime
from shared.config import ConfigError
from shared.physics.targets import TargetSpecError
from shared.protocol.messages import (HwEmpty, HwGoto, HwIq, HwIqRequest, HwPose, MountState, Reply, SimLoad,
                                      SimLoaded, TruthQuery)
from shared.scenario import from_dict, load_scenario
from sim_svc.world import Pose, World

log = logging.getLogger(__name__)


def _pose_msg(p: Pose) -> HwPose:
    return HwPose(t=p.t, axis1_enc_deg=p.axis1_enc_deg, axis2_enc_deg=p.axis2_enc_deg, moving=p.moving,
                  t_start=p.t_start, stopped=p.stopped)


class SimService:
    def __init__(self, rt: ServiceRuntime, world: World):
        self.rt = rt
        self.world = world
        keys, bus = rt.keys, rt.bus
        # Motion gets its own worker so that a stop reaches the world during a paced slew.
        self.motion = Worker("sim-motion")
        if world.from_telemetry:
            # A real mount drives the dish: the sim is its sky and receiver, and follows its telemetry.
            bus.subscribe(keys.tm("mount", "state"), self.on_mount_state, rt.worker)
        else:
            bus.serve(keys.hw("mount", "goto"), self.on_goto, self.motion)
            bus.serve(keys.hw("mount", "home"), lambda *_: _pose_msg(self.world.home()), self.motion)
            bus.serve(keys.hw("mount", "stop"), self.on_stop, rt.worker)
            bus.serve(keys.hw("mount", "read"), lambda *_: _pose_msg(self.world.read()), rt.worker)
        bus.serve(keys.hw("sdr", "iq"), self.on_iq, rt.worker)
        bus.serve(keys.query("sim", "truth"), self.on_truth, rt.worker)
        bus.serve(keys.cmd("sim", "load"), self.on_load, rt.worker)

    def on_goto(self, parts, env, msg: HwGoto):
        return _pose_msg(self.world.goto(msg.axis1_deg, msg.axis2_deg, msg.rate1_deg_s, msg.rate2_deg_s,
                                         (msg.drift1_deg_s, msg.drift2_deg_s)))

    def on_mount_state(self, parts, env, msg: MountState):
        if msg.geometry == self.world.geometry.name and msg.measured_axis1_deg is not None:
            axes = (msg.measured_axis1_deg, msg.measured_axis2_deg)
        elif self.world.geometry.name == "azel":
            axes = (msg.measured_az_deg, msg.measured_el_deg)
        else:
            axes = (msg.measured_x_deg, msg.measured_y_deg)
        self.world.observe_mount(msg.hw_t, *axes)

    def on_stop(self, parts, env, msg):
        self.world.stop()
        return HwEmpty()

    def on_iq(self, parts, env, msg: HwIqRequest):
        self.world.sync_clock()
        block = self.world.iq(msg.duration_s)
        return HwIq(t_start=block.t_start, t_end=block.t_end, sample_rate_hz=block.sample_rate_hz,
                    carrier_bin=block.carrier_bin, iq=np.ascontiguousarray(block.iq, "<c8").tobytes())

    def on_truth(self, parts, env, msg: TruthQuery):
        try:
            return self.world.truth(msg.t)
        except TargetSpecError as exc:  # far from the sim's clock: refused, and the world as it was
            return Reply(accepted=False, reason=str(exc))

    def on_load(self, parts, env, msg: SimLoad):
        try:
            scenario = from_dict(msg.scenario).with_seed(msg.seed)
        except ConfigError as exc:
            return Reply(accepted=False, reason=f"scenario rejected: {exc}")
        self.world.load(scenario, msg.seed, self.world.speed if self.rt.args.speed is not None else None)
        log.info("loaded scenario %s (seed %d)", scenario.name, msg.seed)
        return Reply(accepted=True, data=SimLoaded(t=self.world.t))

    def state(self) -> dict:
        return self.world.state()

    def close(self) -> None:
        self.world.stop()
        self.motion.close()


def build(rt: ServiceRuntime, config) -> SimService:
    scenario = load_scenario(rt.args.scenario)
    world = World(scenario, speed=rt.args.speed)
    return SimService(rt, world)
