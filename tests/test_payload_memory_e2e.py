"""Large payloads leave no memory behind (issue 24, item 5; docs/SECURITY.md section 10).

Before, each client session that sent 20 one-megabyte queries to `mount/cmd/heartbeat` added
~16-20 MB to the router's and the mount's RSS, never given back: zenoh 1.10 put every message of
3 KiB or more through the sender's 16 MiB shared-memory pool, which the receivers kept mapped for
good (eclipse-zenoh/zenoh#2787).  Now every session and router runs without shared memory and
with a bounded message size, and the mount refuses a payload larger than its subject's largest
valid one before unpacking it.  The real router, sim and mount processes; fresh client sessions.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import SITE
from services.zenoh_conf import make_config, zenoh_settings
from shared.protocol.keys import Keys
from shared.protocol.schema import decode
from shared.protocol.subjects import subject_for

pytestmark = pytest.mark.e2e

KEYS = Keys(SITE)
SESSIONS = 11
QUERIES = 20
MB = 1_000_000


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def one_session(endpoint: str, key: str) -> list[str]:
    """A fresh client session sends QUERIES one-megabyte queries and closes; the reasons it got back."""
    import zenoh

    reasons = []
    with zenoh.open(make_config(zenoh_settings(mode="client", connect=[endpoint], wait_for_router=False))) as s:
        for i in range(QUERIES):
            replies = [r for r in s.get(key, payload=bytes([i % 251]) * MB, timeout=10.0) if r.ok is not None]
            assert len(replies) == 1, f"query {i}: {len(replies)} answers"
            reasons.append(decode(replies[0].ok.payload.to_bytes())[1].reason)
    return reasons


def test_megabyte_queries_from_fresh_sessions_leave_the_router_and_the_mount_as_they_were(bench):
    endpoint = bench.router()
    router = bench.procs[0]
    bench.service("sim", "--speed", "0")
    mount = bench.service("mount")
    key = KEYS.cmd("mount", "heartbeat", "memory-test")
    limit = subject_for(key).max_bytes
    assert limit < 16 * 1024, "a heartbeat's largest valid payload is a few KiB"

    # One session first: what a process allocates once (its first large buffers, glibc's arenas) is
    # not growth.
    assert all(f"payload is {MB} bytes long; mount/cmd/heartbeat takes at most {limit} bytes" in r
               for r in one_session(endpoint, key))
    before = {"router": rss_kib(router.pid), "mount": rss_kib(mount.pid)}
    for _ in range(SESSIONS):
        reasons = one_session(endpoint, key)
        assert len(reasons) == QUERIES and all("takes at most" in r for r in reasons), reasons[:2]
    after = {"router": rss_kib(router.pid), "mount": rss_kib(mount.pid)}
    print(f"\nRSS KiB after 1 session {before}, after {SESSIONS} more {after}")  # shown with -s
    for name in before:
        assert after[name] <= 1.10 * before[name], (name, before[name], after[name])
    # The mount still serves its own: a valid heartbeat is answered.
    import zenoh
    from shared.protocol.messages import Command
    from shared.protocol.schema import encode

    with zenoh.open(make_config(zenoh_settings(mode="client", connect=[endpoint], wait_for_router=False))) as s:
        ok = [r for r in s.get(key, payload=encode(Command(commander="cli/memory-test"), src="cli/memory-test", seq=1,
                                                    t=0.0), timeout=10.0) if r.ok is not None]
        assert ok and decode(ok[0].ok.payload.to_bytes())[1].accepted
