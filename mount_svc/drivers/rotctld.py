"""The rotctld driver: any Hamlib rotator, through Hamlib's network daemon.

Hamlib's rotctld (`rotctld -m MODEL -r DEVICE -t 4533`) speaks a line protocol
on TCP.  The driver uses its extended form (a leading `+`), where every reply
ends with `RPRT n`, so a reply is always delimited:

    +P az el   ->  set_pos: az el / RPRT 0      start a move (returns at once)
    +p         ->  get_pos: / Azimuth: a / Elevation: e / RPRT 0
    +S         ->  stop: / RPRT 0
    +K         ->  park: / RPRT 0

A move is followed by polling the position every `poll_s` until both axes are
within `tolerance_deg` of the goal, a stop cuts it short, or it makes no
progress for `stall_s` (a fault).  A rotator's error (RPRT -n) is a DriverError
named after Hamlib's error code; a connection that fails or drops is LinkDown,
and the next call connects again, so a restarted rotctld is picked up.
Hamlib rotators turn at their own speed: the rates the mount passes are not
sent (most rotators have no speed setting).

A goto with a drift (program track: a dwell on the move) is followed, after it
arrives, by a read and a `P` command along the drift line every `follow_s`, half
a period ahead, as Gpredict sends its positions (a rotator needs time to act
on each: Hamlib's dummy hardly moves when sent one every 0.05 s), until the next
goto, a stop or FOLLOW_MAX_S (a dwell lasts seconds; nothing is followed for
long without a command).
"""

from __future__ import annotations

import socket
import threading
import time

from mount_svc.drivers.base import DriverError, DriverPose, LinkDown
from shared.config import RotctldConfig

# Hamlib's error codes (rig.h, enum rig_errcode_e), as rotctld reports them negated in RPRT.
HAMLIB_ERRORS = {
    1: "invalid parameter", 2: "invalid configuration", 3: "out of memory", 4: "not implemented",
    5: "communication timed out", 6: "I/O error", 7: "internal Hamlib error", 8: "protocol error",
    9: "command rejected by the rotator", 10: "argument truncated", 11: "function not available",
    12: "VFO not targetable", 13: "bus error", 14: "bus busy", 15: "invalid argument", 16: "invalid VFO",
    17: "argument out of domain", 18: "function deprecated", 19: "security error", 20: "rotator not powered",
    21: "limit exceeded", 22: "access denied",
}
MAX_REPLY_LINES = 16  # a reply longer than this is not from rotctld
FOLLOW_MAX_S = 60.0   # a drift is followed at most this long after its goto arrived


def hamlib_error(code: int) -> str:
    return HAMLIB_ERRORS.get(abs(code), "unknown error")


class RotctldDriver:
    def __init__(self, cfg: RotctldConfig):
        self.cfg = cfg
        self.where = f"rotctld at {cfg.host}:{cfg.port}"
        self._sock: socket.socket | None = None
        self._buf = b""
        self._lock = threading.Lock()      # one exchange on the socket at a time
        self._stopping = threading.Event()  # a stop() during goto()
        self._following: tuple[threading.Thread, threading.Event] | None = None  # a drift being followed

    # --- the protocol -----------------------------------------------------------------
    def _connect(self) -> socket.socket:
        try:
            sock = socket.create_connection((self.cfg.host, self.cfg.port), timeout=self.cfg.timeout_s)
        except OSError as exc:
            raise LinkDown(f"{self.where}: cannot connect ({exc.strerror or exc})") from None
        sock.settimeout(self.cfg.timeout_s)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._buf = b""
        return sock

    def _drop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock = None

    def _readline(self, sock: socket.socket) -> str:
        while b"\n" not in self._buf:
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionResetError("rotctld closed the connection")
            self._buf += chunk
            if len(self._buf) > 4096:
                raise ConnectionError("a reply line longer than 4096 bytes")
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode("ascii", "replace").strip()

    def ask(self, command: str) -> list[str]:
        """Send one extended command; its reply lines before `RPRT 0`.  Raises DriverError/LinkDown."""
        with self._lock:
            if self._sock is None:
                self._sock = self._connect()
            sock = self._sock
            try:
                sock.sendall(f"+{command}\n".encode("ascii"))
                lines = []
                while len(lines) < MAX_REPLY_LINES:
                    line = self._readline(sock)
                    if line.startswith("RPRT"):
                        code = _rprt(line)
                        break
                    lines.append(line)
                else:
                    raise ConnectionError(f"no RPRT line in {MAX_REPLY_LINES} lines")
            except (OSError, ConnectionError, UnicodeError) as exc:
                self._drop()
                raise LinkDown(f"{self.where}: {command!r} got no answer ({exc})") from None
        if code != 0:
            raise DriverError(f"{self.where}: {command.split()[0]!r} failed: RPRT {code} ({hamlib_error(code)})")
        return lines

    # --- the driver interface ---------------------------------------------------------------
    def read(self) -> DriverPose:
        lines = self.ask("p")
        values = {}
        for line in lines:
            key, _, value = line.partition(":")
            values[key.strip().lower()] = value.strip()
        try:
            return DriverPose(time.time(), float(values["azimuth"]), float(values["elevation"]))
        except (KeyError, ValueError):
            raise DriverError(f"{self.where}: cannot read a position in {lines!r}") from None

    follows_drift = True  # by P commands along the drift line, after the move arrives

    def goto(self, axis1_deg: float, axis2_deg: float, rate1_deg_s: float, rate2_deg_s: float,
             drift: tuple[float, float] | None = None) -> DriverPose:
        self._end_follow()
        pose = self._move(axis1_deg, axis2_deg)
        if drift is not None and any(drift) and not pose.stopped:
            self._follow(axis1_deg, axis2_deg, drift)
        return pose

    def _follow(self, axis1_deg: float, axis2_deg: float, drift: tuple[float, float]) -> None:
        """Send the rotator along axis + drift x t, every follow_s, from now, on a thread of its own."""
        done, start = threading.Event(), time.monotonic()

        def run() -> None:
            period = self.cfg.follow_s
            while not done.wait(period):
                t = time.monotonic() - start + period / 2  # where the path is half a period on
                if t > FOLLOW_MAX_S:
                    return
                try:
                    self.read()  # as Gpredict does: Hamlib's dummy rotator advances its motion only when read
                    self.ask(f"P {axis1_deg + drift[0] * t:.3f} {axis2_deg + drift[1] * t:.3f}")
                except DriverError:  # out of the rotator's range, or the link: the next command says why
                    return

        thread = threading.Thread(target=run, name="rotctld-follow", daemon=True)
        self._following = (thread, done)
        thread.start()

    def _end_follow(self) -> None:
        following, self._following = self._following, None
        if following is not None:
            following[1].set()
            # It may be in the middle of its read and its P: each exchange has its timeout.
            following[0].join(2 * self.cfg.timeout_s + 1.0)

    def _move(self, axis1_deg: float, axis2_deg: float) -> DriverPose:
        self._stopping.clear()
        self.ask(f"P {axis1_deg:.3f} {axis2_deg:.3f}")
        tol, started = self.cfg.tolerance_deg, time.monotonic()
        last, last_progress = None, started
        while True:
            stopped = self._stopping.wait(self.cfg.poll_s)
            pose = self.read()
            if stopped:
                return DriverPose(pose.t, pose.axis1_deg, pose.axis2_deg, stopped=True)
            if abs(pose.axis1_deg - axis1_deg) <= tol and abs(pose.axis2_deg - axis2_deg) <= tol:
                return pose
            now = time.monotonic()
            here = (pose.axis1_deg, pose.axis2_deg)
            if here != last:
                last, last_progress = here, now
            elif now - last_progress > self.cfg.stall_s:
                raise DriverError(f"{self.where}: the rotator stopped at ({here[0]:.2f}, {here[1]:.2f}) short of "
                                  f"({axis1_deg:.2f}, {axis2_deg:.2f}) for {self.cfg.stall_s:g} s")

    def stop(self) -> None:
        self._stopping.set()
        self._end_follow()
        self.ask("S")

    def home(self) -> DriverPose | None:
        return None  # a Hamlib rotator's controller knows its zero: the mount drives to it

    def close(self) -> None:
        self._end_follow()
        with self._lock:
            self._drop()


def _rprt(line: str) -> int:
    try:
        return int(line.split()[1])
    except (IndexError, ValueError):
        raise ConnectionError(f"a malformed report line {line!r}") from None
