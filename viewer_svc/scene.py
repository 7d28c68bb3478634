"""The 3D scene: ground and compass, the dish on its X-over-Y mount, the beam, the target's
true and ephemeris directions, this step's aim and scan points, the predicted track and
the SNR map on the sky and on an X-Y plane around the target (a dwell doubted for interference
in magenta).

Built once; each frame only reassigns what changed (see ViewerModel's versions).
"""

from __future__ import annotations

import numpy as np

from viewer_svc import geometry as g
from viewer_svc.model import Snapshot, reference_xy

TRUE_RGB = (230, 40, 40)
EPHEMERIS_RGB = (255, 140, 0)
AIM_RGB = (30, 140, 255)
SCAN_RGB = (255, 255, 255)
TRACK_RGB = (255, 140, 0)
DOUBTED_RGB = (255, 0, 255)  # a dwell the receiver's RFI flags doubted (sdr.snr quality): magenta, off the colour scale
BOARD_CENTRE = np.array([0.0, -6.5, 0.03])  # the X-Y plane lies on the ground, south of the dish
BOARD_HALF = 2.5


class Scene:
    def __init__(self, server, beamwidth_deg: float, colours: g.ColourScale, board_half_deg: float):
        self.s = server.scene
        self.colours = colours
        self.beamwidth = beamwidth_deg
        self.board_half_deg = board_half_deg
        self._seen: dict = {"map": -1, "track": (-1, -1), "step": False}  # False: nothing drawn yet
        self._last_pose: tuple | None = None
        s = self.s
        s.set_up_direction("+z")
        # Without the environment map the dish's far side would be black: light it from the sky.
        s.add_light_hemisphere("/light/sky", sky_color=(235, 240, 255), ground_color=(90, 90, 80), intensity=1.2)
        s.add_grid("/ground", width=24.0, height=24.0, plane="xy", cell_size=1.0, section_size=4.0)
        for name, (e, n) in {"N": (0, 1), "E": (1, 0), "S": (0, -1), "W": (-1, 0)}.items():
            s.add_label(f"/compass/{name}", name, position=(11.0 * e, 11.0 * n, 0.2), font_screen_scale=1.6,
                        anchor="center-center")
        s.add_frame("/sky", show_axes=False, position=(0.0, 0.0, g.AXIS_HEIGHT))
        for el in (0.0, 30.0, 60.0):
            s.add_line_segments(f"/sky/el{int(el)}", g.elevation_circle(el), (150, 150, 170), thickness=0.02)
        # Pedestal, the fixed Y axle (east-west), the X axle riding on it (north-south), the dish.
        v, f = g.cylinder(0.18, g.AXIS_HEIGHT - 0.2, "z")
        s.add_mesh_simple("/pedestal", v, f, color=(120, 120, 130), position=(0.0, 0.0, (g.AXIS_HEIGHT - 0.2) / 2))
        s.add_frame("/mount", show_axes=False, position=(0.0, 0.0, g.AXIS_HEIGHT))
        v, f = g.cylinder(0.07, 1.2, "x")
        s.add_mesh_simple("/mount/y_axle", v, f, color=(90, 90, 100))
        self.y_frame = s.add_frame("/mount/y", show_axes=False)
        v, f = g.cylinder(0.06, 1.0, "y")
        s.add_mesh_simple("/mount/y/x_axle", v, f, color=(200, 120, 40))
        self.x_frame = s.add_frame("/mount/y/x", show_axes=False)
        v, f = g.paraboloid()
        s.add_mesh_simple("/mount/y/x/dish", v, f, color=(225, 225, 235), side="double", position=(0.0, 0.0, 0.15))
        v, f = g.cylinder(0.05, 0.12, "z")
        s.add_mesh_simple("/mount/y/x/feed", v, f, color=(60, 60, 60), position=(0.0, 0.0, 0.15 + g.DISH_FOCAL))
        v, f = g.cone(g.SKY_RADIUS, beamwidth_deg / 2.0)
        s.add_mesh_simple("/mount/y/x/beam", v, f, color=AIM_RGB, opacity=0.25, side="double", cast_shadow=False,
                          receive_shadow=False)
        # Directions and points on the sky.
        empty = np.zeros((1, 3), np.float32)
        self.true_dir = s.add_line_segments("/sky/true", np.zeros((1, 2, 3), np.float32), TRUE_RGB, thickness=0.03,
                                            visible=False)
        self.true_pt = s.add_icosphere("/sky/true_pt", radius=0.09, color=TRUE_RGB, visible=False)
        self.eph_dir = s.add_line_segments("/sky/ephemeris", np.zeros((1, 2, 3), np.float32), EPHEMERIS_RGB,
                                           thickness=0.03, visible=False)
        self.eph_pt = s.add_icosphere("/sky/ephemeris_pt", radius=0.07, color=EPHEMERIS_RGB, visible=False)
        self.aim = s.add_icosphere("/sky/aim", radius=0.06, color=AIM_RGB, visible=False)
        self.scans = s.add_point_cloud("/sky/scans", empty, SCAN_RGB, point_size=0.08, point_shape="circle",
                                       precision="float32", visible=False)
        self.snr_sky = s.add_point_cloud("/sky/snr_map", empty, (0, 0, 0), point_size=0.06, point_shape="circle",
                                         precision="float32", visible=False)
        self.track = s.add_line_segments("/sky/track", np.zeros((1, 2, 3), np.float32), TRACK_RGB, thickness=0.025,
                                         visible=False)
        # The X-Y plane around the target, on the ground: a board, its axes and the map on it.
        c, h = BOARD_CENTRE, BOARD_HALF
        corners = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], np.float32) + c
        s.add_line_segments("/xy/frame", g.circle_segments(corners), (80, 80, 90), thickness=0.03)
        cross = np.array([[[-h, 0, 0], [h, 0, 0]], [[0, -h, 0], [0, h, 0]]], np.float32) + c
        s.add_line_segments("/xy/cross", cross, (160, 160, 170), thickness=0.015)
        s.add_mesh_simple("/xy/board", np.array(corners - [0, 0, 0.01], np.float32),
                          np.array([[0, 1, 2], [0, 2, 3]], np.uint32), color=(30, 30, 40), side="double")
        s.add_label("/xy/title", f"SNR around the target: X, Y offsets ±{board_half_deg:g}°",
                    position=tuple(c + [-h, -h - 0.3, 0.0]))
        s.add_label("/xy/xlabel", "+X", position=tuple(c + [h + 0.2, 0, 0]))
        s.add_label("/xy/ylabel", "+Y", position=tuple(c + [0, h + 0.2, 0]))
        ring = np.array([[np.cos(a), np.sin(a), 0.0] for a in np.linspace(0, 2 * np.pi, 48, endpoint=False)])
        self.fwhm_ring = s.add_line_segments(
            "/xy/beam", g.circle_segments(ring * self._board_scale() * beamwidth_deg / 2 + c), AIM_RGB,
            thickness=0.02, visible=False)
        self.snr_xy = s.add_point_cloud("/xy/snr_map", empty, (0, 0, 0), point_size=0.09, point_shape="circle",
                                        precision="float32", visible=False)
        self.xy_target = s.add_icosphere("/xy/target", radius=0.08, color=TRUE_RGB, position=tuple(c))
        server.initial_camera.position = (8.0, -13.0, 8.0)
        server.initial_camera.look_at = (1.5, -2.0, 2.8)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def _board_scale(self) -> float:
        return BOARD_HALF / self.board_half_deg

    def _board(self, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        k = self._board_scale()
        return (np.stack([dx * k, dy * k, np.full_like(dx, 0.02)], axis=-1) + BOARD_CENTRE).astype(np.float32)

    def update(self, snap: Snapshot) -> None:
        m, step = snap.mount, snap.step
        if m is not None:
            pose = (round(m.measured_x_deg, 3), round(m.measured_y_deg, 3))
            if pose != self._last_pose:
                qy, qx = g.mount_rotations(*pose)
                self.y_frame.wxyz = qy
                self.x_frame.wxyz = qx
                self._last_pose = pose
        if step is not self._seen["step"]:  # a new step (or none, for a new session): redraw its points
            self._seen["step"] = step
            self._draw_step(step)
        if snap.ephemeris_xy is not None:
            p = g.sky_points(*snap.ephemeris_xy)[0]
            self.eph_dir.points = np.array([[[0, 0, 0], p * 1.05]], np.float32)
            self.eph_pt.position = tuple(p)
            self.eph_dir.visible = self.eph_pt.visible = True
        else:
            self.eph_dir.visible = self.eph_pt.visible = False
        if snap.map_version != self._seen["map"]:
            self._seen["map"] = snap.map_version
            self._update_map(snap)
        track = (snap.track_version, snap.track_x.size)  # the track ahead shortens as time passes
        if track != self._seen["track"]:
            self._seen["track"] = track
            self._update_track(snap)

    def _draw_step(self, step) -> None:
        if step is not None:
            if step.true_x_deg is not None and step.true_y_deg is not None:
                p = g.sky_points(step.true_x_deg, step.true_y_deg)[0]
                self.true_dir.points = np.array([[[0, 0, 0], p * 1.05]], np.float32)
                self.true_pt.position = tuple(p)
                self.true_dir.visible = self.true_pt.visible = True
            self.aim.position = tuple(g.sky_points(step.aim_x_deg, step.aim_y_deg)[0])
            self.aim.visible = True
            # A step may scan fewer points than three, or none (its dwells all on the estimate).
            if step.scan_x_deg:
                self.scans.points = g.sky_points(step.scan_x_deg, step.scan_y_deg)
            self.scans.visible = bool(step.scan_x_deg)
            ref_x, ref_y = reference_xy(step)
            centre = self._board(np.array([step.aim_x_deg - ref_x]), np.array([step.aim_y_deg - ref_y]))[0]
            self.fwhm_ring.position = tuple(centre - BOARD_CENTRE)
            self.fwhm_ring.visible = True
        else:
            for h in (self.true_dir, self.true_pt, self.aim, self.scans, self.fwhm_ring):
                h.visible = False

    def _update_map(self, snap: Snapshot) -> None:
        n = snap.dwell_snr.size
        if n == 0:
            self.snr_sky.visible = self.snr_xy.visible = False
            return
        trusted = ~snap.dwell_doubted
        self.colours.fit(snap.dwell_snr[trusted] if trusted.any() else snap.dwell_snr)
        rgb = self.colours.colours(snap.dwell_snr)
        rgb[snap.dwell_doubted] = DOUBTED_RGB  # interference on the beacon: not the beam's shape
        self.snr_sky.points = g.sky_points(snap.dwell_x, snap.dwell_y)
        self.snr_sky.colors = rgb
        inside = (np.abs(snap.dwell_dx) <= self.board_half_deg) & (np.abs(snap.dwell_dy) <= self.board_half_deg)
        if inside.any():
            self.snr_xy.points = self._board(snap.dwell_dx[inside], snap.dwell_dy[inside])
            self.snr_xy.colors = rgb[inside]
            self.snr_xy.visible = True
        self.snr_sky.visible = True

    def _update_track(self, snap: Snapshot) -> None:
        ok = np.isfinite(snap.track_x) & np.isfinite(snap.track_y)
        if ok.sum() < 2:
            self.track.visible = False
            return
        p = g.sky_points(snap.track_x, snap.track_y)
        seg = np.stack([p[:-1], p[1:]], axis=1)[ok[:-1] & ok[1:]]
        if len(seg) == 0:
            self.track.visible = False
            return
        self.track.points = seg.astype(np.float32)
        self.track.visible = True
