"""Mount geometries: the X-over-Y mount's axes are the sky frame; an Az/El mount's have a cable
wrap, elevation limits and a zenith keyhole, and the mount core drives either."""

from __future__ import annotations

import math

import pytest

from mount_svc.core import MountCore
from mount_svc.drivers.base import DriverPose
from mount_svc.safety import Rejected, check_position
from shared.physics import coords
from shared.config import ConfigError, Config, SiteConfig, load_config
from shared.protocol.messages import Command, MountGoto
from shared.physics.mount_geometry import AzElGeometry, OutOfReach, XYGeometry, geometry_of

SITE = SiteConfig()


def test_xy_axes_are_the_sky_frame_within_soft_limits():
    g = XYGeometry()
    assert g.to_axes(12.5, -3.0) == (12.5, -3.0)
    assert g.to_sky(12.5, -3.0) == (12.5, -3.0)
    with pytest.raises(OutOfReach, match="x = 86.0000 deg is outside the soft limits"):
        g.to_axes(86.0, 0.0)


@pytest.mark.parametrize("az, el", [(125.0, 63.0), (10.0, 30.0), (300.0, 45.0), (180.0, 12.0)])
def test_azel_round_trip_through_the_sky_frame(az, el):
    g = AzElGeometry()
    x, y = coords.azel_to_xy(az, el)
    a, e = g.to_axes(x, y)
    assert a % 360.0 == pytest.approx(az, abs=1e-9) and e == pytest.approx(el, abs=1e-9)
    assert g.to_sky(a, e) == pytest.approx((x, y), abs=1e-9)


def test_azel_cable_wrap_takes_the_azimuth_nearest_the_current_one():
    g = AzElGeometry(az_min_deg=0.0, az_max_deg=450.0)
    x, y = coords.azel_to_xy(20.0, 40.0)
    assert g.to_axes(x, y, near=(350.0, 40.0))[0] == pytest.approx(380.0)  # no unwinding through north
    assert g.to_axes(x, y, near=(100.0, 40.0))[0] == pytest.approx(20.0)
    x, y = coords.azel_to_xy(200.0, 40.0)
    assert g.to_axes(x, y, near=(380.0, 40.0))[0] == pytest.approx(200.0)  # 560 is past the cable limit


def test_a_rotator_with_180_deg_of_elevation_points_over_the_top_and_stays_on_the_side_it_is_on():
    g = AzElGeometry(az_min_deg=0.0, az_max_deg=450.0, el_max_deg=180.0)
    x, y = coords.azel_to_xy(322.0, 30.0)
    assert g.to_axes(x, y) == pytest.approx((322.0, 30.0))  # upright unless asked: the lowest azimuth
    assert g.to_axes(x, y, near=(140.0, math.nan)) == pytest.approx((142.0, 150.0))  # the side asked for
    assert g.to_sky(142.0, 150.0) == pytest.approx((x, y), abs=1e-9)  # the same direction
    x2, y2 = coords.azel_to_xy(330.0, 35.0)
    assert g.to_axes(x2, y2, near=(142.0, 150.0)) == pytest.approx((150.0, 145.0))  # and stays over
    assert g.to_axes(x2, y2, near=(322.0, 30.0)) == pytest.approx((330.0, 35.0))
    # A rotator to 90 deg has no such side, and one to 150 deg only above 30 deg of elevation.
    assert AzElGeometry(el_max_deg=90.0).to_axes(x, y, near=(140.0, math.nan)) == pytest.approx((322.0, 30.0))
    short = AzElGeometry(el_max_deg=150.0)
    low = coords.azel_to_xy(322.0, 20.0)
    assert short.to_axes(*low, near=(140.0, math.nan)) == pytest.approx((322.0, 20.0))
    assert short.to_axes(x, y, near=(140.0, math.nan)) == pytest.approx((142.0, 150.0))


def test_azel_keyhole_and_elevation_limits_refuse():
    g = AzElGeometry(keyhole_deg=2.0, el_min_deg=5.0)
    with pytest.raises(OutOfReach, match="zenith keyhole"):
        g.to_axes(*coords.azel_to_xy(30.0, 88.5))
    with pytest.raises(OutOfReach, match="outside the limits"):
        g.to_axes(*coords.azel_to_xy(30.0, 3.0))
    narrow = AzElGeometry(az_min_deg=0.0, az_max_deg=300.0)  # less than a turn: the config refuses it
    with pytest.raises(OutOfReach, match="cable limits"):
        narrow.to_axes(*coords.azel_to_xy(330.0, 40.0))


def test_check_position_applies_the_site_mask_after_the_axes():
    g = AzElGeometry()
    with pytest.raises(Rejected, match="below the limit 10.0"):
        check_position(*coords.azel_to_xy(90.0, 5.0), g, SITE)
    assert check_position(*coords.azel_to_xy(90.0, 5.0), g, SITE, is_stow=True)[1] == pytest.approx(5.0)


def test_config_chooses_and_checks_the_geometry():
    cfg = load_config(data={"mount": {"geometry": "azel", "az_min_deg": -180, "az_max_deg": 450}})
    g = geometry_of(cfg.mount)
    assert isinstance(g, AzElGeometry) and g.az_min_deg == -180.0
    assert cfg.mount.axis_rates == (6.0, 6.0) and cfg.mount.stow_axes == (0.0, 90.0)
    with pytest.raises(ConfigError, match="full turn"):
        load_config(data={"mount": {"geometry": "azel", "az_min_deg": 0, "az_max_deg": 300}})
    with pytest.raises(ConfigError, match="Az/El"):
        load_config(data={"mount": {"driver": "rotctld"}})
    with pytest.raises(ConfigError, match=r"\[mount\] field 'geometry'"):
        load_config(data={"mount": {"geometry": "altaz"}})


class AxisDriver:
    """Records what the core sends a driver, in the driver's axes."""

    def __init__(self, start=(0.0, 90.0)):
        self.pose = DriverPose(0.0, *start)
        self.sent = []

    def goto(self, a, b, ra, rb):
        self.sent.append((a, b, ra, rb))
        self.pose = DriverPose(self.pose.t + 1.0, a, b)
        return self.pose

    def stop(self):
        pass

    def read(self):
        return self.pose

    def home(self):
        return None

    def close(self):
        pass


def _azel_core(start=(0.0, 90.0)):
    from services.bus import InlineWorker

    cfg = Config(mount=load_config(data={"mount": {"geometry": "azel", "rate_az_deg_s": 3.0,
                                                   "rate_el_deg_s": 2.0}}).mount)
    drv, published = AxisDriver(start), []
    return MountCore(drv, cfg, published.append, motion=InlineWorker()), drv, published


def test_an_azel_mount_core_drives_az_el_and_reports_the_sky_frame():
    core, drv, published = _azel_core()
    reply = core.handle("goto", MountGoto(commander="t/a", az_deg=125.0, el_deg=63.0), "t/a")
    assert reply.accepted, reply
    a, e, ra, rb = drv.sent[-1]
    assert (a, e) == pytest.approx((125.0, 63.0)) and (ra, rb) == (3.0, 2.0)
    st = published[-1]
    assert st.geometry == "azel" and st.measured_axis1_deg == pytest.approx(125.0)
    # Thaicom-4's direction, in the sky frame the agent speaks (NOTES.md: about x = 21.86, y = -16.28).
    assert (st.measured_x_deg, st.measured_y_deg) == pytest.approx(coords.azel_to_xy(125.0, 63.0), abs=1e-9)
    assert (st.measured_x_deg, st.measured_y_deg) == pytest.approx((21.86, -16.28), abs=0.05)
    assert (st.measured_az_deg, st.measured_el_deg) == pytest.approx((125.0, 63.0))


def test_an_azel_mount_tracks_through_north_on_its_cable_wrap():
    core, drv, _ = _azel_core(start=(350.0, 40.0))
    for az in (355.0, 359.0, 3.0, 8.0):
        assert core.handle("goto", MountGoto(commander="t/a", az_deg=az, el_deg=40.0), "t/a").accepted
    assert [round(s[0], 6) for s in drv.sent] == [355.0, 359.0, 363.0, 368.0]


def test_a_goto_may_name_the_turn_of_the_cable_wrap():
    # A pass met from az 0 that runs 60 -> 0 -> 340 deg: the nearest turn (60) would unwrap at north,
    # the one the agent plans (420) holds it.  The hint picks among the turns that point there; one
    # past the wrap's ends is not taken, and an X/Y mount has no wrap to pick.
    core, drv, _ = _azel_core(start=(0.0, 30.0))
    assert core.handle("goto", MountGoto(commander="t/a", az_deg=60.0, el_deg=30.0, near_az_deg=420.0), "t/a").accepted
    assert core.handle("goto", MountGoto(commander="t/a", az_deg=55.0, el_deg=30.0), "t/a").accepted
    assert [round(s[0], 6) for s in drv.sent] == [420.0, 415.0]  # the next moves stay on that turn
    assert core.handle("goto", MountGoto(commander="t/a", az_deg=200.0, el_deg=30.0, near_az_deg=530.0), "t/a").accepted
    assert round(drv.sent[-1][0], 6) == 200.0  # 560 is past the cable limit
    from services.bus import InlineWorker

    xy = MountCore(AxisDriver(), Config(), lambda st: None, motion=InlineWorker())
    assert xy.handle("goto", MountGoto(commander="t/a", x_deg=5.0, y_deg=5.0, near_az_deg=400.0), "t/a").accepted


def test_an_azel_mount_refuses_the_keyhole_and_moves_nothing():
    core, drv, published = _azel_core()
    n = len(published)
    reply = core.handle("goto", MountGoto(commander="t/a", az_deg=10.0, el_deg=89.5), "t/a")
    assert not reply.accepted and "keyhole" in reply.reason
    assert drv.sent == [] and len(published) == n


def test_an_azel_mount_stows_on_its_axes():
    core, drv, published = _azel_core(start=(100.0, 30.0))
    assert core.handle("stow", Command(commander="t/a"), "t/a").accepted
    assert drv.sent[-1][:2] == (0.0, 90.0) and published[-1].state == "STOWED"
