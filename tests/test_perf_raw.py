"""`beamlock bench --perf`'s raw Zenoh yardstick: the echo round-trips through a real router, a
missing echo is a bounded failure, and the rows carry the mount's ratio over the raw round trip.
No timing is asserted here: the figures belong to the benchmark command."""

from __future__ import annotations

import sys
import time

import pytest

from beamlock import bench as bench_cmd
from services import raw_echo
from shared.protocol.keys import Keys
from tests.conftest import SITE


@pytest.mark.e2e
def test_raw_echo_round_trips_through_a_router(bench):
    bench.router()
    bench.spawn("raw-echo", [sys.executable, "-m", "services.raw_echo", "--connect", bench.endpoint,
                             "--site", SITE, "--reply-bytes", "99"])
    session = bench.client()
    key = raw_echo.echo_key(Keys(SITE))
    assert raw_echo.wait_ready(session, key, timeout_s=20.0), bench.procs[-1].output()
    assert raw_echo.ask_once(session, key, b"\x00" * 87, 2.0) == b"\x00" * 99
    ms = raw_echo.round_trip_ms(session, key, b"\x00" * 87, 2.0)
    assert ms is not None and ms > 0


@pytest.mark.e2e
def test_an_echo_on_its_own_session_in_process_and_a_missing_one(bench):
    bench.router()
    echo_session, session = bench.client(), bench.client()
    key = raw_echo.echo_key(Keys(SITE))
    handle = raw_echo.declare_echo(echo_session, key, b"pong")
    try:
        assert raw_echo.wait_ready(session, key, timeout_s=10.0)
        assert raw_echo.ask_once(session, key, None, 2.0) == b"pong"
    finally:
        handle.undeclare()
    # Nobody serves this key: each get ends at its timeout with None, no hang.
    nobody = f"{raw_echo.ECHO_ROOT}/{SITE}/nobody-here"
    t0 = time.monotonic()
    assert raw_echo.round_trip_ms(session, nobody, b"x", 0.3) is None
    assert raw_echo.wait_ready(session, nobody, timeout_s=0.5, each_s=0.2) is False
    assert time.monotonic() - t0 < 5.0


def samples(ms, failures=0, errors=None):
    s = {"ms": list(ms), "failures": failures, "rounds": len(ms) + failures, "request_bytes": 87, "reply_bytes": 99}
    return s | ({"errors": errors} if errors is not None else {})


def test_rows_carry_the_ratio_of_the_medians_and_the_failures():
    raw, mount = bench_cmd.round_trip_rows(samples([0.2, 0.4, 0.3, 5.0], failures=1), samples([0.5, 0.6, 0.7]))
    assert raw["what"] == bench_cmd.RAW_WHAT and mount["what"] == bench_cmd.MOUNT_WHAT
    assert raw["median_ms"] == pytest.approx(0.35) and raw["failures"] == 1 and raw["rounds"] == 5
    assert "target_ms" not in raw and "ratio_to_raw" not in raw
    assert raw["p99_ms"] > raw["median_ms"]
    assert mount["median_ms"] == pytest.approx(0.6)
    assert mount["ratio_to_raw"] == pytest.approx(0.6 / 0.35)
    assert mount["target_ratio_to_raw"] == 1.5
    assert mount["target_ms"] == 1.0 and mount["ratio_to_target"] == pytest.approx(0.6)

    text = bench_cmd.format_perf([raw, mount])
    lines = text.splitlines()
    assert lines[0].startswith(bench_cmd.RAW_WHAT) and "0.350 ms median" in lines[0] and "p99" in lines[0]
    assert "1/5 failed" in lines[0]
    assert lines[1].startswith(bench_cmd.MOUNT_WHAT) and "0.600 ms median" in lines[1] and "target 1.0 ms" in lines[1]
    assert "over the raw Zenoh round trip" in lines[2] and "1.71 x" in lines[2] and "target <= 1.5 x" in lines[2]


def test_a_side_that_never_answered_is_an_error_row_without_a_ratio():
    raw, mount = bench_cmd.round_trip_rows(samples([0.3]), samples([], failures=4, errors=["no answer on k"]))
    assert "median_ms" not in mount and "ratio_to_raw" not in mount
    assert mount["failures"] == 4 and "no answer in 4 rounds" in mount["error"] and "no answer on k" in mount["error"]
    raw, mount = bench_cmd.round_trip_rows(samples([], failures=3), samples([0.6]))
    assert "error" in raw and mount["median_ms"] == pytest.approx(0.6) and "ratio_to_raw" not in mount
    text = bench_cmd.format_perf([raw, mount])
    assert "no answer in 3 rounds" in text and "over the raw" not in text
