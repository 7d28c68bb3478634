"""`beamlock rotctld`: the mount behind Hamlib's rotctld protocol, for Gpredict, SatNOGS and rotctl.

A client that drives a rotator through Hamlib's network rotator (model 2,
"NET rotctl", e.g. `rotctl -m 2 -r HOST:4533`) sees the mount as one:

    \\dump_state      the limits (asked first by every Hamlib client)
    p, \\get_pos      the mount's measured azimuth and elevation (its telemetry), or RPRT -5 (Hamlib's
                     timeout, as from a rotator that does not answer) when the mount is not live: its
                     liveliness token gone, or its state unanswered once its telemetry is older than
                     BusMountLink.FRESH_S; the log says why
    P az el          a goto, when the server runs with --allow-commands: it goes through the
                     mount's safety checks like every other commander's, and a refusal is
                     RPRT -9 (Hamlib's "command rejected") with the reason in the log
    S, \\stop         stop the mount (with --allow-commands)
    K, \\park         stow the mount (with --allow-commands)
    _, \\get_info     what this is
    q                close the connection

A leading `+` asks for Hamlib's extended replies (`get_pos:` / `Azimuth: a` / ... / `RPRT 0`).
The protocol is `RotctlProtocol` (no network: unit-tested); `serve()` puts it on TCP.
"""

from __future__ import annotations

import logging
import math
import socketserver
import threading
import time
from dataclasses import dataclass
from typing import Protocol

log = logging.getLogger("beamlock.rotctld")

DEFAULT_PORT = 4533  # Hamlib's
MAX_LINE = 256
MAX_CLIENTS = 16
IDLE_TIMEOUT_S = 600.0
# Hamlib error codes (negated in RPRT lines)
EINVAL, ENIMPL, ETIMEOUT, ERJCTED = 1, 4, 5, 9


class MountLink(Protocol):
    def position(self) -> tuple[float, float] | None:
        """Measured (azimuth, elevation), or None when the mount is not live (problem() says why)."""

    def problem(self) -> str | None:
        """Why the mount is not live now (gone from the bus, not answering), or None."""

    def limits(self) -> dict[str, float]:
        """min_az, max_az, min_el, max_el."""

    def goto(self, az_deg: float, el_deg: float, near_az_deg: float | None = None) -> str | None:
        """Send a goto (the sky's azimuth and elevation; near_az_deg: the mount's azimuth asked for,
        which names the wrap's turn and side); None when accepted, else the mount's reason."""

    def stop(self) -> str | None: ...

    def park(self) -> str | None: ...


@dataclass(frozen=True)
class Command:
    short: str
    long: str
    args: int
    writes: bool


COMMANDS = [
    Command("p", "get_pos", 0, False), Command("P", "set_pos", 2, True), Command("S", "stop", 0, True),
    Command("K", "park", 0, True), Command("_", "get_info", 0, False), Command("", "dump_state", 0, False),
]
BY_NAME = {c.short: c for c in COMMANDS if c.short} | {"\\" + c.long: c for c in COMMANDS}


class RotctlProtocol:
    """One client connection's commands, answered from the mount (no network here)."""

    def __init__(self, link: MountLink, allow_commands: bool, info: str = "beamlock mount"):
        self.link = link
        self.allow_commands = allow_commands
        self.info = info

    def handle(self, line: str) -> tuple[str, bool]:
        """The reply to one line, and whether the connection ends."""
        text = line.strip()
        extended = text.startswith("+")
        if extended:
            text = text[1:].lstrip()
        if not text:
            return "", False
        if text in ("q", "Q", "\\quit"):
            return "", True
        name, *args = text.split()
        cmd = BY_NAME.get(name)
        if cmd is None:
            log.info("unknown command %r", name[:40])
            return _report(ENIMPL), False
        if len(args) != cmd.args:
            return self._reply(cmd, extended, error=EINVAL), False
        if cmd.writes and not self.allow_commands:
            log.info("refused %s: this server is read-only (start it with --allow-commands)", cmd.long)
            return self._reply(cmd, extended, error=ERJCTED), False
        return getattr(self, f"_{cmd.long}")(cmd, extended, args), False

    # --- replies --------------------------------------------------------------------------
    def _reply(self, cmd: Command, extended: bool, values: list[tuple[str, str]] = (), error: int = 0) -> str:
        if extended:
            head = [f"{cmd.long}:"] + [f"{k}: {v}" for k, v in values]
            return "\n".join(head + [f"RPRT {-error}"]) + "\n"
        if error or not values:
            return _report(error) if (error or cmd.writes) else ""
        return "\n".join(v for _, v in values) + "\n"

    def _get_pos(self, cmd, extended, args) -> str:
        pos = self.link.position()
        if pos is None:
            return self._reply(cmd, extended, error=ETIMEOUT)
        return self._reply(cmd, extended, [("Azimuth", f"{pos[0]:.2f}"), ("Elevation", f"{pos[1]:.2f}")])

    def _set_pos(self, cmd, extended, args) -> str:
        try:
            az, el = (float(a) for a in args)
        except ValueError:
            return self._reply(cmd, extended, error=EINVAL)
        if not (math.isfinite(az) and math.isfinite(el)):
            return self._reply(cmd, extended, error=EINVAL)
        if 90.0 < el <= 180.0:
            # Over the top, as a client in flip mode (Gpredict) sends to a rotator with 180 deg of
            # elevation: the direction az + 180, 180 - el, on that side of the mount where it has one.
            refused = self.link.goto((az + 180.0) % 360.0, 180.0 - el, az)
        else:
            refused = self.link.goto(az, el)
        return self._outcome(cmd, extended, refused, f"goto {az:.2f} {el:.2f}")

    def _stop(self, cmd, extended, args) -> str:
        return self._outcome(cmd, extended, self.link.stop(), "stop")

    def _park(self, cmd, extended, args) -> str:
        return self._outcome(cmd, extended, self.link.park(), "park")

    def _outcome(self, cmd, extended, refused: str | None, what: str) -> str:
        if refused is not None:
            log.info("mount refused %s: %s", what, refused)
            return self._reply(cmd, extended, error=ERJCTED)
        return self._reply(cmd, extended)

    def _get_info(self, cmd, extended, args) -> str:
        why = self.link.problem()
        if why:
            log.warning("%s asked: the mount is not live: %s", cmd.long, why)
        return self._reply(cmd, extended, [("Info", self.info + (f" (not live: {why})" if why else ""))])

    def _dump_state(self, cmd, extended, args) -> str:
        why = self.link.problem()
        if why:
            log.warning("%s asked: the mount is not live (its last limits are sent): %s", cmd.long, why)
        lim = self.link.limits()
        # The form rotctld sends and Hamlib's network rotator (model 2) reads: protocol version 1,
        # the model, then the limits.
        return ("1\n2\n" + "".join(f"{k}={lim[k]:.6f}\n" for k in ("min_az", "max_az", "min_el", "max_el"))
                + "south_zero=0\nrot_type=AzEl\ndone\n")


def _report(error: int) -> str:
    return f"RPRT {-error}\n"


# --- the mount on the bus --------------------------------------------------------------------
class BusMountLink:
    """MountLink over beamlock's bus: telemetry for the position, the mount's commands for the rest."""

    STATE_TIMEOUT_S = 3.0
    COMMAND_TIMEOUT_S = 5.0
    # Telemetry younger than this is the mount's position as it is; older (the mount publishes on change
    # only), the mount is asked, and a mount that does not answer is not live.  Hamlib clients poll `p`
    # every second or so: a dead mount fails within FRESH_S + the ask's timeout.
    FRESH_S = 2.0
    ASK_TIMEOUT_S = 1.0

    def __init__(self, bus, clock=time.monotonic):
        from services.bus import Worker

        self.bus = bus
        self.clock = clock
        self._latest = None
        self._heard = -math.inf  # when the mount last said where it is (telemetry, or its state)
        self._mounts: set[str] = set()  # the mounts' liveliness tokens now
        self._ever_alive = False
        self._said: str | None = None  # the last problem logged (each change is logged once)
        self._mount_cfg: dict = {}
        self._site_cfg: dict = {}
        self._lock = threading.Lock()
        self._worker = Worker("rotctld-telemetry")
        bus.subscribe(bus.keys.tm("mount", "state"), self._on_state, self._worker)
        bus.watch_liveliness(bus.keys.alive_of("mount"), self._on_alive, self._worker, history=True)
        self._fetch_state(self.STATE_TIMEOUT_S)

    def _on_state(self, parts, env, msg) -> None:
        with self._lock:
            self._latest, self._heard = msg, self.clock()

    def _on_alive(self, parts, alive: bool) -> None:
        with self._lock:
            if alive:
                self._mounts.add(parts.name)
                self._ever_alive = True
            else:
                self._mounts.discard(parts.name)

    def _fetch_state(self, timeout: float) -> str | None:
        """Ask the mount where it is now, and its limits (it publishes on change only); why not, or None."""
        from services.bus import BusError
        from shared.protocol.messages import MountState, ServiceState

        try:
            st = self.bus.request(self.bus.keys.state("mount"), timeout=timeout)
        except BusError as exc:
            return str(exc)
        if not isinstance(st, ServiceState):
            return f"the mount's state is a {st.TYPE}"
        body = dict(st.state)
        try:
            msg = MountState.from_state(body)
        except ValueError as exc:  # SchemaError: not a mount's state
            return f"not a mount's state: {exc}"
        with self._lock:
            self._mount_cfg, self._site_cfg = body.get("mount", {}), body.get("site", {})
            if self._latest is None or self.clock() - self._heard > self.FRESH_S:
                self._latest = msg
            self._heard = self.clock()
        return None

    def problem(self) -> str | None:
        with self._lock:
            gone = self._ever_alive and not self._mounts
            stale = self.clock() - self._heard > self.FRESH_S
        if gone:
            why = "the mount left the bus (its liveliness token is gone)"
        elif stale and (err := self._fetch_state(self.ASK_TIMEOUT_S)) is not None:
            why = f"the mount does not answer ({err})"
        else:
            why = None
        if why != self._said:
            (log.warning if why else log.info)("mount %s", f"not live: {why}" if why else "live again")
            self._said = why
        return why

    def position(self) -> tuple[float, float] | None:
        if self.problem() is not None:
            return None
        with self._lock:
            st = self._latest
        if st is None:
            return None
        az = st.measured_axis1_deg if st.geometry == "azel" and st.measured_axis1_deg is not None else st.measured_az_deg
        return float(az), float(st.measured_el_deg)

    def limits(self) -> dict[str, float]:
        if not self._mount_cfg:
            self._fetch_state(self.STATE_TIMEOUT_S)
        m, s = self._mount_cfg, self._site_cfg
        if m.get("geometry") == "azel":
            return {"min_az": m["az_min_deg"], "max_az": m["az_max_deg"],
                    "min_el": max(m["el_min_deg"], s.get("elevation_limit_deg", 0.0)), "max_el": m["el_max_deg"]}
        # An X-over-Y mount reaches every azimuth; below the site's limit it will not go.
        return {"min_az": 0.0, "max_az": 360.0, "min_el": float(s.get("elevation_limit_deg", 0.0)), "max_el": 90.0}

    def _command(self, verb: str, msg) -> str | None:
        from services.bus import BusError
        from shared.protocol.messages import Reply

        try:
            reply = self.bus.request(self.bus.keys.cmd("mount", verb), msg, timeout=self.COMMAND_TIMEOUT_S)
        except BusError as exc:
            return f"mount not answering: {exc}"
        if isinstance(reply, Reply) and not reply.accepted:
            return reply.reason
        return None

    def goto(self, az_deg: float, el_deg: float, near_az_deg: float | None = None) -> str | None:
        from shared.protocol.messages import MountGoto
        from shared.protocol.schema import SchemaError

        try:
            msg = MountGoto(commander=self.bus.src, az_deg=az_deg, el_deg=el_deg, track=False, near_az_deg=near_az_deg)
        except (SchemaError, ValueError) as exc:
            return str(exc)
        return self._command("goto", msg)

    def stop(self) -> str | None:
        from shared.protocol.messages import Command

        return self._command("stop", Command(commander=self.bus.src, reason="rotctld client"))

    def park(self) -> str | None:
        from shared.protocol.messages import Command

        return self._command("stow", Command(commander=self.bus.src, reason="rotctld client"))

    def close(self) -> None:
        self._worker.close()


# --- TCP ----------------------------------------------------------------------------------------
class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address, protocol_factory):
        self.protocol_factory = protocol_factory
        self.clients = threading.BoundedSemaphore(MAX_CLIENTS)
        super().__init__(address, _Handler)


class _Handler(socketserver.StreamRequestHandler):
    timeout = IDLE_TIMEOUT_S

    def handle(self) -> None:
        if not self.server.clients.acquire(blocking=False):
            self.wfile.write(_report(ERJCTED).encode())
            return
        peer = "%s:%d" % self.client_address[:2]
        log.info("client %s connected", peer)
        proto = self.server.protocol_factory()
        try:
            while True:
                raw = self.rfile.readline(MAX_LINE + 1)
                if not raw:
                    break
                if len(raw) > MAX_LINE:
                    self.wfile.write(_report(EINVAL).encode())
                    break
                reply, done = proto.handle(raw.decode("ascii", "replace"))
                if reply:
                    self.wfile.write(reply.encode("ascii"))
                if done:
                    break
        except (OSError, TimeoutError):
            pass
        finally:
            self.server.clients.release()
            log.info("client %s left", peer)


def serve(host: str, port: int, protocol_factory) -> _Server:
    """Listen (raises OSError if the port is taken); the caller runs serve_forever()."""
    return _Server((host, port), protocol_factory)
