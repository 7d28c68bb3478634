"""mount_svc on the bus: command queryables, state telemetry, the watchdog's eyes."""

from __future__ import annotations

import threading

from mount_svc.core import VERBS, MountCore
from mount_svc.drivers import make_driver
from services.runtime import ServiceRuntime
from shared.config import to_dict


class MountService:
    def __init__(self, rt: ServiceRuntime, config):
        self.rt = rt
        k = rt.keys
        self.driver = make_driver(config.mount, rt)
        self.core = MountCore(self.driver, config, lambda m: rt.bus.publish(k.tm("mount", "state"), m,
                                                                              t=m.hw_t or None))
        rt.bus.serve_verbs("mount", {verb: self._verb(verb) for verb in VERBS}, rt.worker)
        # A killed commander's token disappears within milliseconds: stop at once.
        rt.bus.watch_liveliness(k.alive_all(), self._on_liveliness, rt.worker, history=False)
        self._stop = threading.Event()
        self._ticker = threading.Thread(target=self._tick, name="mount-watchdog", daemon=True)
        self._ticker.start()
        self.core._set()  # publish the initial state

    def _verb(self, verb: str):
        # The bus has checked the payload against the verb's subject (every mount command needs one)
        # and set the envelope's login from the key's by/<login>.
        return lambda env, msg: self.core.handle(verb, msg, env.src, env.login)

    def _on_liveliness(self, parts, alive: bool) -> None:
        if not alive:
            self.core.commander_gone(f"{parts.service}/{parts.name}")

    def _tick(self) -> None:
        while not self._stop.wait(0.1):
            self.rt.worker.submit(self.core.watchdog_check)
            self.rt.worker.submit(self.core.report_drift)

    def state(self) -> dict:
        return self.core.state() | {"mount": to_dict(self.core.mount), "site": to_dict(self.core.site)}

    def close(self) -> None:
        self._stop.set()
        self.core.close()


def build(rt: ServiceRuntime, config) -> MountService:
    return MountService(rt, config)
