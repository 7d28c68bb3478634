"""The rotctld mount driver against Hamlib's real rotctld (dummy rotator) on loopback."""

from __future__ import annotations

import threading
import time

import pytest

from mount_svc.core import MountCore
from mount_svc.drivers.base import DriverError, LinkDown
from mount_svc.drivers.rotctld import RotctldDriver
from services.bus import InlineWorker
from services.launcher import free_port
from shared.config import Config, RotctldConfig, load_config
from shared.protocol.messages import Command, MountGoto


def _driver(port: int, **kw) -> RotctldDriver:
    return RotctldDriver(RotctldConfig(port=port, poll_s=0.05, timeout_s=2.0, **kw))


@pytest.mark.hamlib
def test_reads_moves_and_arrives(rotctld):
    drv = _driver(rotctld.port)
    assert (drv.read().axis1_deg, drv.read().axis2_deg) == (0.0, 0.0)
    t0 = time.monotonic()
    pose = drv.goto(3.0, 1.5, 1.0, 1.0)
    took = time.monotonic() - t0
    assert pose.axis1_deg == pytest.approx(3.0, abs=0.1) and pose.axis2_deg == pytest.approx(1.5, abs=0.1)
    assert not pose.stopped
    assert 0.3 < took < 5.0  # the dummy turns 6 deg/s: the driver waited for the move
    drv.close()


@pytest.mark.hamlib
def test_a_rotator_error_is_a_driver_error_named_after_hamlib(rotctld):
    drv = _driver(rotctld.port)
    with pytest.raises(DriverError, match=r"'P' failed: RPRT -1 \(invalid parameter\)") as info:
        drv.goto(10.0, 95.0, 1.0, 1.0)  # the dummy's elevation stops at 90
    assert not isinstance(info.value, LinkDown)
    assert drv.read().axis2_deg == 0.0  # and nothing moved


@pytest.mark.hamlib
def test_stop_cuts_a_move_short(rotctld):
    drv = _driver(rotctld.port)
    out = {}
    t = threading.Thread(target=lambda: out.update(pose=drv.goto(60.0, 0.0, 1.0, 1.0)))
    t.start()
    time.sleep(0.5)  # let it turn a little (it takes 10 s to get there)
    drv.stop()
    t.join(5.0)
    assert not t.is_alive()
    assert out["pose"].stopped and 0.5 < out["pose"].axis1_deg < 30.0


@pytest.mark.net
def test_unreachable_rotctld_is_a_link_down_naming_the_address():
    port = free_port()
    drv = _driver(port)
    t0 = time.monotonic()
    with pytest.raises(LinkDown, match=f"rotctld at 127.0.0.1:{port}: cannot connect"):
        drv.read()
    assert time.monotonic() - t0 < 3.0


@pytest.mark.hamlib
def test_a_dying_rotctld_is_a_link_down_and_a_restarted_one_is_picked_up(rotctld):
    drv = _driver(rotctld.port)
    drv.read()
    rotctld.kill()
    with pytest.raises(LinkDown, match="got no answer|cannot connect"):
        drv.read()
    rotctld.start()  # the same port again
    assert drv.read().axis1_deg == 0.0


@pytest.mark.hamlib
def test_the_mount_core_on_rotctld_faults_then_recovers_when_it_returns(rotctld):
    cfg = Config(mount=load_config(data={"mount": {"driver": "rotctld", "geometry": "azel",
                                                   "rotctld": {"port": rotctld.port, "poll_s": 0.05}}}).mount)
    published = []
    core = MountCore(RotctldDriver(cfg.mount.rotctld), cfg, published.append, motion=InlineWorker())
    assert core.snap.state == "IDLE"
    assert core.handle("goto", MountGoto(commander="t/a", az_deg=2.0, el_deg=20.0), "t/a").accepted
    assert published[-1].state == "TRACKING" and published[-1].measured_el_deg == pytest.approx(20.0, abs=0.1)
    rotctld.kill()
    assert core.handle("goto", MountGoto(commander="t/a", az_deg=4.0, el_deg=21.0), "t/a").accepted
    assert published[-1].state == "FAULT" and "driver not answering" in published[-1].reason
    # Refused while in FAULT: nothing is sent.
    assert not core.handle("goto", MountGoto(commander="t/a", az_deg=4.0, el_deg=21.0), "t/a").accepted
    rotctld.start()
    core._last_try = -1e9
    core.watchdog_check()  # the once-a-second retry
    assert core.snap.state == "IDLE" and core.snap.reason == "driver connected"
    assert core.handle("stop", Command(commander="t/a"), "t/a").accepted
    core.close()


@pytest.mark.hamlib
def test_a_goto_with_drift_is_followed_by_positions_along_it_until_a_stop(rotctld):
    drv = _driver(rotctld.port)
    try:
        pose = drv.goto(10.0, 20.0, 6.0, 6.0, drift=(1.0, 0.5))
        arrived = time.monotonic()
        assert pose.axis1_deg == pytest.approx(10.0, abs=0.1)
        time.sleep(2.2)
        now = drv.read()
        t = time.monotonic() - arrived
        # The dummy turns 6 deg/s and is sent a position half a period ahead every 0.5 s (follow_s).
        assert now.axis1_deg == pytest.approx(10.0 + 1.0 * t, abs=0.6)
        assert now.axis2_deg == pytest.approx(20.0 + 0.5 * t, abs=0.6)
        drv.stop()
        held = drv.read()
        time.sleep(0.5)
        assert drv.read().axis1_deg == pytest.approx(held.axis1_deg, abs=0.05)  # no more positions after a stop
        drv.goto(12.0, 21.0, 6.0, 6.0)  # a goto without drift holds where it arrives
        time.sleep(0.5)
        assert drv.read().axis1_deg == pytest.approx(12.0, abs=0.1)
    finally:
        drv.close()
