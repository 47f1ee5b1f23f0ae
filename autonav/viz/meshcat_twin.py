"""The virtual twin in meshcat: a display sink at the edge of the system.

Nothing in the core imports this module; the CLI hands it what to draw. The
meshcat server is started as a subprocess bound to 127.0.0.1 unless a host is given
(:mod:`autonav.viz.server`), and ends with the view.
"""

from __future__ import annotations

import contextlib
import io
import math
from collections.abc import Iterable

import numpy as np
import trimesh
from numpy.typing import NDArray

from autonav.viz.server import LOOPBACK, start_server
from autonav.world import World

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# The top-level groups of the twin's scene (each gets the framing offset; see TwinView.frame_camera).
SCENE_GROUPS = ("world", "plan", "robot", "magnet", "arm", "xray", "centerline")

# Colours (0xRRGGBB).
LUMEN = 0x3A8DDE
BLOCK = 0xCCCCCC
START = 0x22AA22
GOAL = 0xDD3333
FIDUCIAL = 0xFFAA00
CENTERLINE = 0x111111
ROUTE = 0xFF00FF


class TwinView:
    """A live meshcat scene of one world (units: the scene is drawn in metres, input in mm).

    Parameters
    ----------
    world : World
        The world to draw.
    host : str
        The address the server binds (both its web page and its ZeroMQ socket).
    port : int or None
        The web page's port (None: the first free one from 7000).
    """

    def __init__(self, world: World, host: str = LOOPBACK, port: int | None = None) -> None:
        import meshcat

        self.server = start_server(host, port)
        try:
            # meshcat prints its URL on start-up; keep library output clean (stdout may carry JSON).
            with contextlib.redirect_stdout(io.StringIO()):
                self.vis = meshcat.Visualizer(zmq_url=self.server.zmq_url)
            self.world = world
            lo, hi = world.lumen.mesh.bounds
            # Lines as tubes of 0.6 % of the phantom's size (a few pixels wide in the framed
            # view), at most 0.4 of the robot's radius so the robot stays visible on them.
            self.line_radius_mm = float(min(0.006 * float(np.max(hi - lo)), 0.4 * world.robot.radius_mm))
            self._draw_world()
            self.frame_camera()
        except BaseException:
            self.server.close()
            raise

    @property
    def url(self) -> str:
        return self.server.web_url

    @property
    def host(self) -> str:
        return self.server.host

    def reconnect(self) -> None:
        """A fresh request socket (one interrupted between send and reply cannot send again)."""
        win = self.vis.window
        with contextlib.suppress(Exception):
            win.zmq_socket.close(linger=0)
        win.connect_zmq()

    def close(self) -> None:
        """Close the connection and stop the server (safe to call twice)."""
        with contextlib.suppress(Exception):
            self.vis.window.zmq_socket.close(linger=0)
        self.server.close()

    def __enter__(self) -> TwinView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- drawing -------------------------------------------------------------

    def _mesh(self, path: str, mesh: trimesh.Trimesh, color: int, opacity: float) -> None:
        import meshcat.geometry as g

        geom = g.TriangularMeshGeometry(mesh.vertices * 1e-3, mesh.faces)
        mat = g.MeshLambertMaterial(color=color, opacity=opacity, transparent=opacity < 1.0)
        self.vis[path].set_object(geom, mat)

    def _sphere(self, path: str, center_mm: Iterable[float], radius_mm: float, color: int) -> None:
        import meshcat.geometry as g
        import meshcat.transformations as tf

        self.vis[path].set_object(g.Sphere(radius_mm * 1e-3), g.MeshLambertMaterial(color=color))
        self.vis[path].set_transform(tf.translation_matrix(np.asarray(list(center_mm)) * 1e-3))

    def polyline(
        self, path: str, points_mm: NDArray[np.float64], color: int = CENTERLINE, radius_mm: float | None = None
    ) -> None:
        """Draw a polyline, (n, 3) mm, twin frame, as a thin tube (WebGL draws lines 1 px wide).

        ``radius_mm`` defaults to a fraction of the phantom's size, so it reads at any zoom.
        """
        import meshcat.geometry as g

        pts = np.asarray(points_mm, float)
        r = self.line_radius_mm if radius_mm is None else float(radius_mm)
        tube = tube_mesh(pts, r)
        if tube is None:
            return
        v, f = tube
        self.vis[path].set_object(g.TriangularMeshGeometry(v * 1e-3, f), g.MeshBasicMaterial(color=color))

    def _draw_world(self) -> None:
        w = self.world
        self.vis.delete()
        self._mesh("world/lumen", w.lumen.mesh, LUMEN, 0.45)
        if w.twin_mesh_path is not None:
            from autonav.geometry import read_mesh

            block = read_mesh(w.twin_mesh_path)
            self._mesh("world/twin", block, BLOCK, 0.12)
        self._sphere("world/start", w.start.position_mm, 1.5, START)
        for goal in w.goals:
            self._sphere(f"world/goals/{goal.name}", goal.position_mm, 1.5, GOAL)
        for f in w.fiducials:
            self._sphere(f"world/fiducials/{f.name}", f.position_mm, 0.5 * f.diameter_mm, FIDUCIAL)
        for i, p in enumerate(w.truth_centerline):
            self.polyline(f"world/truth/{i}", np.array([p.start_mm, p.end_mm]), 0x888888)

    def frame_camera(self, bounds_mm: NDArray[np.float64] | None = None) -> None:
        """Frame the phantom (or ``bounds_mm``, (2, 3) mm) in a top view, +y up: the clinician's view.

        meshcat's orbit controls always turn about the scene origin, and moving the camera's
        group does not move that target (a page of the aorta, 250 mm from the origin, was
        blank). So the drawing is shifted instead: every top-level group of the twin gets the
        translation that puts the framed box's centre at the origin, and the camera looks down
        at it from a height that fits the box in the view.
        """
        import meshcat.transformations as tf

        lo, hi = (np.asarray(bounds_mm, float) if bounds_mm is not None else self.world.lumen.mesh.bounds) * 1e-3
        c = 0.5 * (lo + hi)
        self.offset_m = -c
        for group in SCENE_GROUPS:
            self.vis[group].set_transform(tf.translation_matrix(self.offset_m))
        # Height that fits the larger of the box's x and y extents (meshcat's 75 degree vertical
        # field of view, a 4:3 page), plus a margin; +z (up in the twin) is +y in meshcat's camera frame.
        ext = hi - lo
        half = 0.5 * max(float(ext[0]) * 0.75, float(ext[1]), 1e-3)
        height = 1.15 * half / math.tan(math.radians(37.5)) + float(ext[2])
        self.vis["/Cameras/default"].set_transform(np.eye(4))
        # meshcat's 1 m grid and axes sit at the (shifted) origin, crossing the phantom: off.
        self.vis["/Grid"].set_property("visible", False)
        self.vis["/Axes"].set_property("visible", False)
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [0.0, height, 1e-3 * height])

    def static_html(self) -> str:
        """Self-contained HTML page of the current scene."""
        return str(self.vis.static_html())


def tube_mesh(points_mm: NDArray[np.float64], radius_mm: float, sides: int = 6) -> tuple[FloatArray, IntArray] | None:
    """A tube around a polyline: (vertices (m, 3) mm, faces (k, 3)), or None for fewer than 2 points.

    Each point gets a ring of ``sides`` vertices across the local direction (the ring's normal
    is carried along the curve, so the tube does not twist); neighbouring rings are joined.
    """
    p = np.asarray(points_mm, float)
    if len(p) >= 2:
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
        p = p[keep]
    if len(p) < 2:
        return None
    t = np.gradient(p, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n = np.cross(t[0], ref)
    n /= np.linalg.norm(n)
    ang = 2 * np.pi * np.arange(sides) / sides
    rings = []
    for i in range(len(p)):
        n = n - (n @ t[i]) * t[i]
        nn = float(np.linalg.norm(n))
        if nn < 1e-9:  # a hairpin: start the ring's normal afresh
            n = np.cross(t[i], ref if abs(t[i] @ ref) < 0.9 else np.array([0.0, 1.0, 0.0]))
            nn = float(np.linalg.norm(n))
        n = n / nn
        b = np.cross(t[i], n)
        rings.append(p[i] + radius_mm * (np.cos(ang)[:, None] * n + np.sin(ang)[:, None] * b))
    v = np.vstack(rings)
    ring0 = np.arange(len(p) - 1)[:, None] * sides
    jj = np.arange(sides)[None, :]
    kk = (jj + 1) % sides
    f1 = np.stack([ring0 + jj, ring0 + kk, ring0 + sides + kk], axis=-1).reshape(-1, 3)
    f2 = np.stack([ring0 + jj, ring0 + sides + kk, ring0 + sides + jj], axis=-1).reshape(-1, 3)
    return v, np.vstack([f1, f2]).astype(np.int64)


# --------------------------------------------------------------------------- the run's live twin

ESTIMATE = 0x1F5FD0
TRUTH = 0x22AA22
MAGNET = 0x8A8A8A
AXIS = 0xFF6600
TRAIL = 0x1F5FD0


def _axis_transform(p_mm: NDArray[np.float64], axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """A transform that puts meshcat's y-aligned cylinder along ``axis`` at ``p_mm`` (scene in m)."""
    y = np.array([0.0, 1.0, 0.0])
    a = np.asarray(axis, float) / max(float(np.linalg.norm(axis)), 1e-12)
    v = np.cross(y, a)
    s, c = float(np.linalg.norm(v)), float(y @ a)
    T = np.eye(4)
    if s < 1e-9:
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx * ((1 - c) / (s * s))
    T[:3, :3] = R
    T[:3, 3] = np.asarray(p_mm, float) * 1e-3
    return T


class TwinSink:
    """The run's virtual twin in meshcat: a :class:`~autonav.runner.RunSink`.

    Draws the twin (semi-transparent), the centerline graph, the route and goal, the robot
    estimate with its uncertainty (2-sigma ellipsoid) and the truth, the trail, the magnet
    with its spin axis and the arm's reach, and the latest X-ray frame on a panel beside the
    twin with the seed's three speeds, the frame rate and the latency written under it.

    Parameters
    ----------
    record : path or None
        Write a self-contained HTML replay (meshcat animation of robot, truth and magnet) here
        when the run ends.
    image_every : int
        Send the X-ray panel every this many frames (PNG encoding costs a few ms).
    view : TwinView or None
        An existing view to draw into (its server is reused).
    host : str
        The address a new view's server binds.
    show_reach : bool
        Draw the arm's reach (a wireframe sphere of the reach radius around its base).
    """

    def __init__(
        self,
        world: World,
        record: str | None = None,
        image_every: int = 3,
        view: TwinView | None = None,
        host: str = LOOPBACK,
        show_reach: bool = False,
    ) -> None:
        self.view = view or TwinView(world, host=host)
        self.show_reach = show_reach
        self.vis = self.view.vis
        self.record = record
        self.image_every = max(1, int(image_every))
        self._trail: list[NDArray[np.float64]] = []
        self._k = 0
        self._anim: object | None = None
        self._fps = world.imaging.pulse_rate_pps  # replaced by the measured frame rate once frames arrive
        self._t_last: float | None = None
        self._panel_pose: NDArray[np.float64] | None = None
        self._two_sigma_mm = np.zeros(3)
        self._min_sd_mm = 0.5 * world.robot.radius_mm
        self.html_path: str | None = None

    @property
    def url(self) -> str:
        return self.view.url

    def start(self, world: World, route: object, calibration: object) -> None:
        import meshcat.geometry as g
        import meshcat.transformations as tf

        from autonav.episode.assets import centerline_for

        cl = centerline_for(world)
        for i, (_, _, d) in enumerate(cl.graph.edges(data=True)):
            self.view.polyline(f"plan/centerline/{i}", d["points_mm"], CENTERLINE)
        # The estimate see-through and a little larger than the robot, the truth solid inside it:
        # both stay visible when they agree (the opaque estimate used to hide the truth).
        self.vis["robot/estimate"].set_object(
            g.Sphere(1.3 * world.robot.radius_mm * 1e-3),
            g.MeshLambertMaterial(color=ESTIMATE, opacity=0.35, transparent=True),
        )
        self.vis["robot/uncertainty"].set_object(
            g.Sphere(1e-3), g.MeshLambertMaterial(color=ESTIMATE, opacity=0.2, transparent=True)
        )
        self.vis["robot/truth"].set_object(g.Sphere(world.robot.radius_mm * 1e-3), g.MeshLambertMaterial(color=TRUTH))
        m = world.magnet
        self.vis["magnet/body"].set_object(
            g.Cylinder(m.length_mm * 1e-3, 0.5 * m.diameter_mm * 1e-3), g.MeshLambertMaterial(color=MAGNET)
        )
        self.vis["magnet/axis"].set_object(
            g.Cylinder(1.6 * m.length_mm * 1e-3, 1.5e-3), g.MeshLambertMaterial(color=AXIS)
        )
        lim = world.arm
        if self.show_reach:  # off by default: the 800 mm sphere filled the view
            self.vis["arm/reach"].set_object(
                g.Sphere(lim.reach_mm * 1e-3),
                g.MeshBasicMaterial(color=0x999999, wireframe=True, opacity=0.15, transparent=True),
            )
            self.vis["arm/reach"].set_transform(tf.translation_matrix(np.asarray(lim.base_mm, float) * 1e-3))
        lo, hi = world.lumen.mesh.bounds
        # The X-ray panel: beside the twin (above it in the top view), facing up (+z), as wide as the phantom.
        width = float(hi[0] - lo[0]) * 1e-3
        self._panel_size = (width, width * 0.75)
        centre = [0.5 * (lo[0] + hi[0]) * 1e-3, (hi[1] * 1e-3) + 0.6 * width + 0.02, 0.5 * (lo[2] + hi[2]) * 1e-3]
        self._panel_pose = tf.translation_matrix(centre)
        # Frame the phantom and the panel together.
        panel_hi = 1e3 * (np.array(centre) + [0.5 * width, 0.5 * width * 0.9, 0.0])
        self.view.frame_camera(np.vstack([lo, np.maximum(hi, panel_hi)]))
        if self.record:
            from meshcat.animation import Animation

            self._anim = Animation(default_framerate=int(round(self._fps)))
        self._draw_route(route)

    def _draw_route(self, route: object) -> None:
        if route is None:
            return
        # Thicker than the centerline it runs along, so it shows on top of it.
        self.view.polyline(
            "plan/route",
            route.points_mm,  # type: ignore[attr-defined]
            ROUTE,
            radius_mm=1.6 * self.view.line_radius_mm,
        )

    def _panel(self, rec: object) -> None:
        import cv2
        import meshcat.geometry as g

        fr = rec.frame  # type: ignore[attr-defined]
        if fr is None:
            return
        img = cv2.cvtColor(np.asarray(fr.image), cv2.COLOR_GRAY2BGR)
        loc = rec.step.localization  # type: ignore[attr-defined]
        if loc is not None and loc.detection.bbox_px is not None:
            x0, y0, x1, y1 = (int(round(v)) for v in loc.detection.bbox_px)
            cv2.rectangle(img, (x0, y0), (x1, y1), (0, 200, 255), 1)
        v = rec.velocities_mm_s  # type: ignore[attr-defined]
        lat = rec.step.timings_ms["total"]  # type: ignore[attr-defined]
        hud = np.full((60, img.shape[1], 3), 30, np.uint8)
        text1 = f"t {rec.step.time_s:6.2f} s  v {v.get('instant_mm_s', 0):5.2f} / 1s {v.get('avg_1s_mm_s', 0):5.2f} / 10s {v.get('avg_10s_mm_s', 0):5.2f} mm/s"  # type: ignore[attr-defined]
        s2 = self._two_sigma_mm
        text2 = (
            f"{self._fps:.1f} fps  {lat:5.2f} ms  2-sigma {s2[0]:.2f} x {s2[1]:.2f} x {s2[2]:.2f} mm  "
            f"{rec.step.status[:24]}"  # type: ignore[attr-defined]
        )
        cv2.putText(hud, text1, (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        cv2.putText(hud, text2, (6, 48), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        img = np.vstack([img, hud])
        ok, png = cv2.imencode(".png", img)
        if not ok:
            return
        w, h = self._panel_size
        h = w * img.shape[0] / img.shape[1]
        tex = g.ImageTexture(image=g.PngImage(png.tobytes()))
        self.vis["xray/panel"].set_object(g.Box([w, h, 1e-4]), g.MeshBasicMaterial(map=tex))
        if self._panel_pose is not None:
            self.vis["xray/panel"].set_transform(self._panel_pose)

    def frame(self, rec: object) -> None:
        import meshcat.transformations as tf

        step = rec.step  # type: ignore[attr-defined]
        if self._t_last is not None and step.time_s > self._t_last:
            self._fps = 1.0 / (step.time_s - self._t_last)
        self._t_last = step.time_s
        est = step.estimate
        # The truth the frame showed, so marker, estimate and X-ray panel are of one moment.
        truth = getattr(rec, "frame_truth", None) or rec.truth  # type: ignore[attr-defined]
        if step.replanned:
            self._draw_route(rec.route)  # type: ignore[attr-defined]
        poses: dict[str, NDArray[np.float64]] = {}
        if est.valid:
            poses["robot/estimate"] = tf.translation_matrix(est.position_mm * 1e-3)
            sd = np.sqrt(np.clip(np.diag(est.covariance_mm2), 1e-6, None))
            self._two_sigma_mm = 2.0 * sd
            T = tf.translation_matrix(est.position_mm * 1e-3)
            # 2-sigma, drawn at least as large as the robot (a 0.06 mm ellipsoid was invisible);
            # the real size is written on the X-ray panel.
            T[:3, :3] = np.diag(np.maximum(2.0 * sd, 2.0 * self._min_sd_mm))  # the unit sphere is 1 mm
            poses["robot/uncertainty"] = T
            self._trail.append(est.position_mm.copy())
        poses["robot/truth"] = tf.translation_matrix(truth.robot_position_mm * 1e-3)
        arm = truth.arm
        poses["magnet/body"] = _axis_transform(arm.position_mm, arm.axis)
        poses["magnet/axis"] = _axis_transform(arm.position_mm, arm.axis)
        for path, T in poses.items():
            self.vis[path].set_transform(T)
        if self._anim is not None:
            with self._anim.at_frame(self.vis, self._k) as af:  # type: ignore[attr-defined]
                for path, T in poses.items():
                    af[path].set_transform(T)
        if self._k % self.image_every == 0:
            self._panel(rec)
            if len(self._trail) >= 2:
                self.view.polyline("robot/trail", np.array(self._trail), TRAIL)
        self._k += 1

    def close(self, summary: dict[str, object]) -> None:
        """Draw the final trail and write the recording (atomically: a whole file or none)."""
        import zmq

        try:
            self._finish()
        except zmq.ZMQError:
            # A signal between a request and its reply leaves the socket unable to send:
            # a fresh one, and the recording is written all the same.
            self.view.reconnect()
            self._finish()

    def _finish(self) -> None:
        if len(self._trail) >= 2:
            self.view.polyline("robot/trail", np.array(self._trail), TRAIL)
        if self.record:
            from autonav.fileio import write_text_atomic

            if self._anim is not None:
                # Plays on opening, once (it did not play until Controls -> Animations -> play).
                self.vis.set_animation(self._anim, play=True, repetitions=1)
            html = self.view.static_html()
            write_text_atomic(self.record, html)
            self.html_path = str(self.record)
