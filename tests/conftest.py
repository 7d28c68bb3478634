"""Shared fixtures: services in this process on an in-memory bus (the fast suite), and a real
Zenoh router with real service processes on free loopback ports (the `e2e` tests).

A test that needs more than Python carries one of the OUTSIDE markers, which `make test-fast`
leaves out; the guard below fails any other test, naming the marker, if it opens a network socket
or a Zenoh session, starts a process, or loads libiio, librtlsdr or Hamlib.

Nothing here sleeps for a fixed time to let things settle: helpers wait for a
port to accept connections or for a liveliness token to appear.  Everything a
run writes (session records, training runs, stack logs) goes under pytest's
tmp_path, for this process and every process a test starts.
"""

from __future__ import annotations

import importlib
import os
import platform
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from services.launcher import free_port, port_open  # noqa: E402

SITE = "testsite"

# The markers of tests that need more than Python (pyproject.toml declares them with `slow`, and
# `make test-fast` leaves out all six).  A `slow` test is guarded like an unmarked one.
OUTSIDE = ("e2e", "hamlib", "sdr_libs", "net", "process")
# Debian's C libraries the hardware code loads with ctypes, and the marker a test that loads one needs.
NATIVE = {"iio": "sdr_libs", "rtlsdr": "sdr_libs", "hamlib": "hamlib"}


# platform.processor() (a training run's model card) runs `uname -p` once a process and keeps the
# answer: ask it here, so that no test is taken for starting a process for it.
platform.processor()

GUARD_FRAMES = {"note", "guarded", "popen", "cdll", "find"}  # the guard's own wrappers, left out of "at ..."


class _Guard:
    """While an unmarked test's setup, call or teardown runs: each network socket connected, bound
    or sent from, each Zenoh session opened, each process started and each of NATIVE loaded (in any
    thread) is noted, then done as asked; the phase fails afterwards, naming what and where."""

    def __init__(self):
        self.seen: list[str] = []
        self.mp = pytest.MonkeyPatch()

    def note(self, what: str, marker: str) -> None:
        import traceback

        ours = [f"{Path(f.filename).relative_to(ROOT)}:{f.lineno}" for f in traceback.extract_stack()
                if f.filename.startswith(str(ROOT) + os.sep) and not f.filename.startswith(str(ROOT / ".venv"))
                and not (f.filename == __file__ and f.name in GUARD_FRAMES)]
        tests = [f for f in ours if f.startswith("tests/test_")]
        where = " at " + " via ".join(dict.fromkeys(tests[-1:] + ours[-1:])) if ours else ""
        line = f"{what}{where} (mark the test @pytest.mark.{marker})"
        if line not in self.seen:
            self.seen.append(line)

    def install(self) -> None:
        import ctypes
        import ctypes.util
        import multiprocessing.util
        import socket

        def sock(name):
            orig = getattr(socket.socket, name)

            def guarded(s, *args, **kw):
                if s.family != socket.AF_UNIX:
                    self.note(f"socket.{name}({args[0] if args else ''!r})", "net")
                return orig(s, *args, **kw)
            self.mp.setattr(socket.socket, name, guarded)

        for name in ("bind", "connect", "connect_ex", "sendto"):
            sock(name)

        def wrap(owner, name, what, marker="process"):
            orig = getattr(owner, name)

            def guarded(*args, **kw):
                self.note(what(*args, **kw), marker)
                return orig(*args, **kw)
            self.mp.setattr(owner, name, guarded)

        popen_init = subprocess.Popen.__init__

        def popen(p, *args, **kw):
            self.note(f"subprocess.Popen({(args[0] if args else kw.get('args'))!r:.120})", "process")
            popen_init(p, *args, **kw)
        self.mp.setattr(subprocess.Popen, "__init__", popen)
        for name in ("fork", "forkpty", "system", "posix_spawn", "posix_spawnp"):
            if hasattr(os, name):
                wrap(os, name, lambda *a, _n=name, **k: f"os.{_n}({a[0] if a else ''!r:.120})")
        wrap(multiprocessing.util, "spawnv_passfds", lambda path, *a, **k: f"a multiprocessing child ({path})")

        def native(what):
            return next((m for lib, m in NATIVE.items() if what and lib in str(what).lower()), None)

        cdll_init = ctypes.CDLL.__init__

        def cdll(lib, name, *args, **kw):
            if native(name):
                self.note(f"ctypes.CDLL({name!r})", native(name))
            cdll_init(lib, name, *args, **kw)
        self.mp.setattr(ctypes.CDLL, "__init__", cdll)
        find_library = ctypes.util.find_library

        def find(name):
            if native(name):
                self.note(f"ctypes.util.find_library({name!r})", native(name))
            return find_library(name)
        self.mp.setattr(ctypes.util, "find_library", find)
        try:
            import zenoh
        except ImportError:
            return
        wrap(zenoh, "open", lambda *a, **k: "zenoh.open(...): a real Zenoh session", "e2e")

    def check(self, phase: str) -> None:
        self.mp.undo()
        if self.seen:
            pytest.fail(f"this test's {phase} went beyond Python, but it carries none of the markers "
                        f"{', '.join(OUTSIDE)} (`make test-fast` runs it without network, processes or "
                        "Debian packages):\n  " + "\n  ".join(self.seen), pytrace=False)


def _guarded(item, phase: str):
    if any(item.get_closest_marker(m) for m in OUTSIDE):
        return (yield)
    guard = _Guard()
    guard.install()
    try:
        result = yield
    finally:
        guard.check(phase)  # a finding replaces the phase's own failure: it says why it failed
    return result


def pytest_sessionstart(session):
    # matplotlib builds its font cache the first time it is imported on a machine, asking fontconfig
    # (`fc-list`, a process): built here, before any test's guard, so that the first test to draw
    # does not look like a test that starts processes on a fresh machine.
    try:
        import matplotlib.font_manager  # noqa: F401
    except ImportError:
        pass


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item):
    return (yield from _guarded(item, "setup"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item):
    return (yield from _guarded(item, "call"))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_teardown(item, nextitem):
    return (yield from _guarded(item, "teardown"))


@pytest.fixture(scope="session", autouse=True)
def writes_under_tmp(tmp_path_factory):
    """$BEAMLOCK_SESSIONS, $BEAMLOCK_RUNS and $BEAMLOCK_LOGS (shared/paths.py) under tmp_path, and
    $SB3_LOGDIR: a PPO that learns without a tensorboard folder makes an empty log folder there
    (stable_baselines3.common.logger.configure), in the system's temp folder without it."""
    base = tmp_path_factory.mktemp("written")
    mp = pytest.MonkeyPatch()
    for var in ("BEAMLOCK_SESSIONS", "BEAMLOCK_RUNS", "BEAMLOCK_LOGS", "BEAMLOCK_MODELS"):
        mp.setenv(var, str(base / var.split("_")[1].lower()))
    mp.setenv("SB3_LOGDIR", str(base / "sb3"))
    yield base
    mp.undo()


def wait_until(pred, timeout: float = 10.0, what: str = "condition", interval: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


class Proc:
    """A child process whose output is kept for the failure message."""

    def __init__(self, name: str, argv: list[str], log_dir: Path):
        self.name = name
        self.log = log_dir / f"{name}-{len(list(log_dir.glob(name + '*')))}.log"
        self._fh = self.log.open("w")
        self.popen = subprocess.Popen(argv, stdout=self._fh, stderr=subprocess.STDOUT, cwd=ROOT,
                                      env=dict(os.environ, PYTHONUNBUFFERED="1"))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def output(self) -> str:
        self._fh.flush()
        return self.log.read_text()

    def stop(self, sig=signal.SIGTERM, timeout: float = 10.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._fh.close()
        return self.popen.returncode


class Bench:
    """Starts a router and services for one test (or module) and cleans up after it."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: list[Proc] = []
        self.endpoint = ""
        self.sessions = []

    def router(self) -> str:
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        p = self.spawn("router", [sys.executable, "-m", "services.router", "--listen", self.endpoint])
        wait_until(lambda: port_open("127.0.0.1", port) or p.popen.poll() is not None, 20, "the router")
        assert p.popen.poll() is None, p.output()
        return self.endpoint

    def spawn(self, name: str, argv: list[str]) -> Proc:
        p = Proc(name, argv, self.log_dir)
        self.procs.append(p)
        return p

    def service(self, name: str, *args: str, wait: bool = True) -> Proc:
        p = self.spawn(name, [sys.executable, "-m", f"{name}_svc", "--connect", self.endpoint, "--site", SITE, *args])
        if wait:
            self.wait_alive(name, proc=p)
        return p

    def client(self):
        from beamlock.client import connect

        s = connect(self.endpoint)
        self.sessions.append(s)
        return s

    def wait_alive(self, service: str, timeout: float = 30.0, proc: Proc | None = None) -> None:
        from beamlock.client import live_services

        s = self.client()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc is not None and proc.popen.poll() is not None:
                raise AssertionError(f"{service} exited with {proc.popen.returncode}:\n{proc.output()}")
            if live_services(s, SITE, wait_s=0.5, need=(service,)).get(service):
                return
        raise AssertionError(f"{service} not alive after {timeout} s" + (f":\n{proc.output()}" if proc else ""))

    def close(self) -> None:
        for s in self.sessions:
            try:
                s.close()
            except Exception:
                pass
        for p in reversed(self.procs):
            p.stop()


class Rotctld:
    """Hamlib's real rotctld with its dummy rotator (model 1: 6 deg/s on both axes, az -180..450,
    el 0..90) on a free loopback port."""

    def __init__(self, log_dir: Path, port: int | None = None, *options: str):
        self.log_dir = log_dir
        self.port = port or free_port()
        self.options = options  # rotctld's own, e.g. ("-o", "-318"): an azimuth offset
        self.proc: Proc | None = None
        self.start()

    def start(self) -> None:
        self.proc = Proc("rotctld", ["rotctld", "-m", "1", "-T", "127.0.0.1", "-t", str(self.port), *self.options],
                         self.log_dir)
        wait_until(lambda: port_open("127.0.0.1", self.port) or self.proc.popen.poll() is not None, 10, "rotctld")
        assert self.proc.popen.poll() is None, self.proc.output()

    def kill(self) -> None:
        self.proc.stop(signal.SIGKILL)


@pytest.fixture
def rotctld(tmp_path):
    r = Rotctld(tmp_path)
    yield r
    r.proc.stop()


class MemoryStack:
    """Services started in this process, each on its own transport of one in-memory hub: the
    same service code as `python -m <name>_svc`, with no router and no network."""

    def __init__(self):
        from services.memory import MemoryHub

        self.hub = MemoryHub()
        self.running: dict[str, object] = {}
        self.transports: list = []

    def service(self, name: str, *argv: str):
        spec = importlib.import_module(f"{name}_svc.__main__").SERVICE
        running = spec.start(["--site", SITE, "--instance", f"{name}-mem", *argv], self.hub.transport())
        self.running[name] = running
        return running

    def transport(self):
        t = self.hub.transport()
        self.transports.append(t)
        return t

    def bus(self, name: str = "test"):
        from services.bus import Bus
        from shared.protocol.keys import Keys

        return Bus(self.transport(), Keys(SITE), "cli", name)

    def stop(self, name: str) -> None:
        self.running.pop(name).stop()

    def close(self) -> None:
        for t in self.transports:
            t.close()
        for name in reversed(list(self.running)):
            self.stop(name)


@pytest.fixture
def memory():
    m = MemoryStack()
    yield m
    m.close()


@pytest.fixture(scope="module")
def module_memory():
    m = MemoryStack()
    yield m
    m.close()


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    yield b
    b.close()


@pytest.fixture(scope="module")
def module_bench(tmp_path_factory):
    b = Bench(tmp_path_factory.mktemp("bench"))
    yield b
    b.close()


def in_thread(fn) -> tuple[threading.Thread, dict]:
    """Run fn() in a daemon thread (a session a test follows while it meddles); its result lands in
    out["result"], or the exception it raised in out["error"], and the monotonic time it ended in
    out["ended_at"] (a bound on fn is then timed without what the test did meanwhile)."""
    out: dict = {}

    def run():
        try:
            out["result"] = fn()
        except Exception as exc:  # handed to the test
            out["error"] = exc
        finally:
            out["ended_at"] = time.monotonic()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, out


class Scripted:
    """A network stand-in for a learned policy: answers the given actions in turn and keeps the
    observations it was shown."""

    def __init__(self, actions):
        self.actions, self.seen = list(actions), []

    def predict(self, obs, deterministic=True):
        self.seen.append(obs.copy())
        return self.actions[len(self.seen) - 1][None], None


def recorded_dwells(batch) -> list:
    """What a training env's encoders and receiver say at each dwell of its first dish, as the live
    agent gets it: the env's dwells are logged as they happen (a list it appends to)."""
    from agent_svc.policies.base import Dwell

    log, dwell = [], batch._dwell

    def logged(commanded, t_mid):
        enc, snr, err = dwell(commanded, t_mid)
        log.append(Dwell(float(enc[0, 0]), float(enc[0, 1]), float(snr[0]), 0.0, float(t_mid[0])))
        return enc, snr, err

    batch._dwell = logged
    return log


def scenario_file(tmp_path: Path, base: str = "paper-m33.toml", site_name: str = SITE, **sections) -> Path:
    """A copy of a shipped scenario with the test site name and some sections changed."""
    import tomllib

    raw = tomllib.loads((ROOT / "scenarios" / base).read_text())
    raw.setdefault("site", {})["name"] = site_name
    for section, values in sections.items():
        raw.setdefault(section, {}).update(values)
    path = tmp_path / f"scenario-{len(list(tmp_path.glob('scenario-*')))}.toml"
    path.write_text(_to_toml(raw))
    return path


def _to_toml(raw: dict) -> str:
    import datetime as dt

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, dt.datetime):
            return v.isoformat()
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(v)

    out = []
    for section, table in raw.items():
        out.append(f"[{section}]")
        out.extend(f"{k} = {value(v)}" for k, v in table.items())
        out.append("")
    return "\n".join(out)


class Collector:
    """Collects decoded messages from a subscription, for waiting on events."""

    def __init__(self, link, key: str):
        """link: a zenoh session or a Transport (the memory bus)."""
        from services.transport import as_transport
        from shared.protocol.schema import decode

        self.items = []
        self._cond = threading.Condition()

        def on_sample(_key, payload):
            try:
                _, msg = decode(payload)
            except Exception:
                return
            with self._cond:
                self.items.append(msg)
                self._cond.notify_all()

        self.sub = as_transport(link).subscribe(key, on_sample)

    def wait_for(self, pred, timeout: float = 20.0, what: str = "a message"):
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for m in self.items:
                    if pred(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what}; got {len(self.items)} messages, "
                                         f"last: {self.items[-1] if self.items else None}")
                self._cond.wait(left)

    def close(self):
        self.sub.undeclare()
