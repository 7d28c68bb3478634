"""The viewer's geometry, model and controls, without a network or a browser."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT
from shared.physics import coords
from shared.protocol.messages import AgentStatus, AgentStep, MountState, Position
from shared.scenario import load_scenario
from viewer_svc import geometry as g
from viewer_svc.control import POLICIES, initial_target, target_options, with_target
from viewer_svc.model import (
    MAX_DWELLS,
    MAX_PLOT_POINTS,
    ViewerModel,
    alive_markdown,
    readouts,
    readouts_markdown,
)


# Quaternion algebra (wxyz), to compose the scene's nested frames as the browser does.
def quat_rotate(q, v) -> np.ndarray:
    w, x, y, z = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def quat_mul(a, b) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


@pytest.mark.parametrize("x, y", [(0.0, 0.0), (30.0, 0.0), (0.0, 45.0), (21.83, -16.29), (-60.0, 70.0)])
def test_nested_mount_frames_point_the_dish_where_coords_says(x, y):
    qy, qx = g.mount_rotations(x, y)
    dish_axis = quat_rotate(quat_mul(qy, qx), [0.0, 0.0, 1.0])
    np.testing.assert_allclose(dish_axis, coords.xy_to_enu(x, y), atol=1e-12)


def test_x_axle_rides_on_the_y_frame_and_stays_horizontal_east_west_at_y0():
    # The upper (X) axle is the Y frame's north axis; with Y = 0 it lies along north.
    qy, _ = g.mount_rotations(10.0, 0.0)
    np.testing.assert_allclose(quat_rotate(qy, [0, 1, 0]), [0, 1, 0], atol=1e-12)
    qy, _ = g.mount_rotations(10.0, 30.0)
    assert quat_rotate(qy, [0, 1, 0])[2] < 0  # tipped with the Y axis


def test_sky_points_lie_on_the_sphere_at_the_direction():
    p = g.sky_points([0.0, 10.0], [0.0, -20.0])
    np.testing.assert_allclose(np.linalg.norm(p, axis=1), g.SKY_RADIUS, rtol=1e-6)
    np.testing.assert_allclose(p[1] / g.SKY_RADIUS, coords.xy_to_enu(10.0, -20.0), atol=1e-6)


def test_dish_and_beam_meshes_are_well_formed():
    v, f = g.paraboloid()
    assert f.max() < len(v) and v[:, 2].max() == pytest.approx(g.DISH_RADIUS ** 2 / (4 * g.DISH_FOCAL), rel=1e-5)
    v, f = g.cone(10.0, 1.0)
    radius = np.hypot(v[1:, 0], v[1:, 1])
    np.testing.assert_allclose(radius, 10.0 * np.tan(np.radians(1.0)), rtol=1e-5)
    v, f = g.cylinder(0.1, 2.0, "x")
    assert np.ptp(v[:, 0]) == pytest.approx(2.0) and f.max() < len(v)


def test_colour_scale_grows_in_5_db_steps_and_orders_colours():
    cs = g.ColourScale(0.0, 30.0)
    assert not cs.fit(np.array([3.0, 29.0]))
    assert cs.fit(np.array([-7.0, 31.2, np.nan]))
    assert (cs.lo, cs.hi) == (-10.0, 35.0)
    lo, hi = cs.colours([cs.lo, cs.hi])
    assert tuple(lo) != tuple(hi) and cs.bar().shape == (14, 256, 3)
    assert np.array_equal(cs.colours([np.nan])[0], cs.colours([cs.lo])[0])


def _step(sid="s1", step=1, t=1000.0, phase="TRACK", true=(10.0, 20.0), snr=29.0, err=0.01):
    return AgentStep(session_id=sid, step=step, phase=phase, t=t, scan_x_deg=[10.5, 9.5, 10.0],
                     scan_y_deg=[20.0, 20.0, 21.0], scan_snr_db=[25.0, 24.0, 23.0], scan_radius_deg=1.0,
                     aim_cmd_x_deg=10.0, aim_cmd_y_deg=20.0, aim_x_deg=10.01, aim_y_deg=20.0, aim_snr_db=snr,
                     est_x_deg=10.0, est_y_deg=20.0, true_x_deg=true[0] if true else None,
                     true_y_deg=true[1] if true else None, error_deg=err, scored=True)


def _status(sid="s1", phase="TRACK", target=None, t=1000.0):
    return AgentStatus(session_id=sid, phase=phase, policy="fit", t=t, step=3, error_deg=0.01, snr_db=29.0,
                       target=target or {"kind": "catalog", "name": "M33"})


def _mount(x=10.0, y=20.0, state="TRACKING", t=1001.0):
    az, el = coords.xy_to_azel(x, y)
    return MountState(state=state, reason="goto arrived", commanded_x_deg=x, commanded_y_deg=y, measured_x_deg=x,
                      measured_y_deg=y, measured_az_deg=float(az), measured_el_deg=float(el), arrived=True,
                      cmd_id=1, commander="agent/x", hw_t=t)


def test_model_builds_the_snr_map_around_the_target_and_the_plots():
    m = ViewerModel()
    m.on_step(_step())
    m.on_step(_step(step=2, t=1014.0, true=(10.1, 20.0)))
    s = m.snapshot()
    assert s.dwell_snr.size == 8 and s.dwell_snr[3] == 29.0
    # Offsets are from where the target was at each step.
    np.testing.assert_allclose(s.dwell_dx[:4], [0.5, -0.5, 0.0, 0.01], atol=1e-9)
    np.testing.assert_allclose(s.dwell_dx[4:], [0.4, -0.6, -0.1, -0.09], atol=1e-9)
    np.testing.assert_allclose(s.plot_t_h, [0.0, 14.0 / 3600.0])
    # Without a truth the map is centred on the tracker's estimate.
    m.on_step(_step(step=3, t=1028.0, true=None))
    assert m.snapshot().dwell_dx[-1] == pytest.approx(0.01)


def test_model_marks_the_dwells_doubted_for_interference():
    import msgspec

    m = ViewerModel()
    m.on_step(msgspec.structs.replace(_step(), scan_quality=[1.0, 0.0, 0.9], aim_quality=0.3))
    m.on_step(_step(step=2, t=1014.0))  # a step recorded before qualities: every dwell trusted
    assert m.snapshot().dwell_doubted.tolist() == [False, True, False, True] + [False] * 4


def test_model_starts_a_new_map_for_a_new_session_and_asks_for_its_track():
    m = ViewerModel()
    assert m.on_status(_status("s1"))
    m.on_step(_step("s1"))
    assert not m.on_status(_status("s1"))  # same target: no new track needed
    assert m.on_status(_status("s2", target={"kind": "catalog", "name": "Cas A"}))
    s = m.snapshot()
    assert s.dwell_snr.size == 0 and s.plot_t_h.size == 0 and s.target_name == "Cas A"


def test_model_caps_the_map_and_skips_parked_steps_in_plots():
    m = ViewerModel()
    for i in range(MAX_DWELLS // 4 + 10):
        m.on_step(_step(step=i, t=1000.0 + i, phase="PARKED" if i < 5 else "TRACK"))
    s = m.snapshot()
    assert s.dwell_snr.size == MAX_DWELLS and s.plot_t_h.size == MAX_PLOT_POINTS
    m = ViewerModel()
    for i in range(8):
        m.on_step(_step(step=i, t=1000.0 + 3600.0 * i, phase="PARKED" if i < 5 else "TRACK"))
    np.testing.assert_allclose(m.snapshot().plot_t_h, [0.0, 1.0, 2.0])  # from the first step off park


def test_model_interpolates_the_ephemeris_direction_and_keeps_only_the_track_ahead():
    m = ViewerModel()
    target = {"kind": "catalog", "name": "M33"}
    m.on_status(_status(target=target, t=1050.0))
    pos = Position(target="M33", times=[1000.0, 1100.0, 1200.0], ra_deg=None, dec_deg=None, az_deg=[0, 0, 0],
                   el_deg=[50, 50, 50], x_deg=[1.0, 2.0, 3.0], y_deg=[5.0, 6.0, 7.0],
                   above_limit=[True, True, False], el_limit_deg=10.0)
    m.on_track({"kind": "catalog", "name": "Cas A"}, pos)  # for a target no longer shown: ignored
    assert m.snapshot().ephemeris_xy is None
    m.on_track(target, pos)
    s = m.snapshot()
    assert s.ephemeris_xy == pytest.approx((1.5, 5.5))
    assert s.track_x.size == 2 and np.isnan(s.track_x[-1])  # below the limit: no line there
    assert m.track_needs_refresh(3600.0)


def test_readouts_show_the_mount_and_agent():
    m = ViewerModel()
    m.on_status(_status())
    m.on_mount(_mount())
    m.on_step(_step())
    r = readouts(m.snapshot(), 7.0)
    assert r["X / Y"] == "10.000° / 20.000°" and r["SNR"] == "29.00 dB" and r["pointing error"] == "0.0100°"
    assert r["mount"].startswith("TRACKING") and r["agent"].startswith("TRACK (fit)") and r["target"] == "M33"
    assert r["time"] == "1970-01-01 07:16:40 UTC+7"  # the session's time, not the mount's later reading
    md = readouts_markdown(r)
    assert "| **SNR** | 29.00 dB |" in md
    empty = readouts(ViewerModel().snapshot(), 7.0)
    assert empty["SNR"] == "–" and empty["mount"] == "–"


def test_time_is_the_sessions_once_one_is_known():
    m = ViewerModel()
    m.on_mount(_mount(t=5000.0))
    assert m.snapshot().sim_t == 5000.0  # no session yet: the mount's clock
    m.on_status(_status(t=1000.0))  # a new scenario loaded: earlier than the mount's last reading
    assert m.snapshot().sim_t == 1000.0
    m.on_step(_step(t=1014.0))
    assert m.snapshot().sim_t == 1014.0


def test_alive_list_names_missing_services():
    m = ViewerModel()
    m.on_alive("mount", "host-1", True)
    m.on_alive("sdr", "host-2", True)
    m.on_alive("sdr", "host-2", False)
    md = alive_markdown(m.snapshot().alive, ("mount", "sdr"))
    assert "**mount**: alive (host-1)" in md and "**sdr**: **NOT ALIVE**" in md


def test_target_options_and_a_scenario_with_another_target():
    base = load_scenario(ROOT / "scenarios" / "paper-m33.toml")
    opts = target_options(base)
    assert initial_target(base) == "M33" and {"M33", "Cas A", "Cyg A"} <= set(opts)
    sc = with_target(base, opts["Cas A"])
    assert sc.target == {"kind": "catalog", "name": "Cas A"} and sc.t_start == base.t_start
    walk = load_scenario(ROOT / "scenarios" / "random-walk.toml")
    first = next(iter(target_options(walk)))
    assert first == initial_target(walk) and "random-walk" in first
    assert "fit" in POLICIES


@pytest.fixture
def viser_server():
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


@pytest.mark.net
def test_scene_and_panel_draw_a_model_on_a_real_viser_server(viser_server):
    """What a frame assigns, read back from viser's handles (the browser test sees it drawn)."""
    import types

    from viewer_svc.panel import Panel
    from viewer_svc.scene import Scene

    colours = g.ColourScale()
    scene = Scene(viser_server, 2.0, colours, board_half_deg=3.0)
    started = []
    ctl = types.SimpleNamespace(options={"M33": {}, "Cas A": {}}, start=lambda *a: started.append(a),
                                stop=lambda: None, stow=lambda: None)
    panel = Panel(viser_server, ctl, "M33", colours, 7.0)
    m = ViewerModel()
    target = {"kind": "catalog", "name": "M33"}
    m.on_status(_status(target=target, t=1000.0))
    m.on_mount(_mount(x=10.0, y=20.0))
    for i in range(5):
        m.on_step(_step(step=i, t=1000.0 + 14 * i))
    m.on_track(target, Position(target="M33", times=[1000.0, 1500.0, 2000.0, 2500.0], ra_deg=None, dec_deg=None,
                                az_deg=[0] * 4, el_deg=[50] * 4, x_deg=[10.0, 10.5, 11.0, 11.5],
                                y_deg=[20.0] * 4, above_limit=[True] * 4, el_limit_deg=10.0))
    snap = m.snapshot()
    scene.update(snap)
    panel.update(snap, now=100.0)
    assert tuple(scene.y_frame.wxyz) == pytest.approx(g.mount_rotations(10.0, 20.0)[0])
    assert tuple(scene.x_frame.wxyz) == pytest.approx(g.mount_rotations(10.0, 20.0)[1])
    assert scene.snr_sky.visible and len(scene.snr_sky.points) == 20
    assert scene.snr_xy.visible and len(scene.snr_xy.points) == 20  # every dwell is within 3 deg of the target
    assert scene.track.visible and len(scene.track.points) == 2  # the two segments still ahead of t = 1056
    assert scene.eph_pt.visible and scene.true_pt.visible and scene.aim.visible
    assert "| **SNR** | 29.00 dB |" in panel.readouts_md.content
    assert "20 dwells" in panel.bar_md.content
    assert len(panel.snr_plot.data[0]) == 5
    # A new session empties the map.
    m.on_status(_status(sid="s2", target=target))
    scene.update(m.snapshot())
    assert not scene.snr_sky.visible and not scene.aim.visible


def test_extra_targets_load_and_join_the_list_after_the_catalogue(tmp_path):
    from shared.config import ConfigError
    from shared.paths import VIEWER_TARGETS
    from viewer_svc.control import load_targets

    base = load_scenario(ROOT / "scenarios" / "paper-m33.toml")
    extra = load_targets(VIEWER_TARGETS, base.config.site)
    assert extra["GEO 119.5E"]["kind"] == "tle"
    opts = list(target_options(base, extra))
    assert opts.index("GEO 119.5E") > opts.index("Orion A")
    bad = tmp_path / "bad.toml"
    bad.write_text('[targets."nowhere"]\nkind = "radec"\nra_deg = 10.0\n')
    with pytest.raises(ConfigError, match=r"bad.toml: targets.nowhere: .*dec_deg"):
        load_targets(bad, base.config.site)
    bad.write_text('[target]\nkind = "catalog"\nname = "M33"\n')
    with pytest.raises(ConfigError, match="unknown section"):
        load_targets(bad, base.config.site)
    with pytest.raises(ConfigError, match="no such file"):
        load_targets(tmp_path / "missing.toml", base.config.site)
