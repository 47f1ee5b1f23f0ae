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
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from autonav.viz.server import LOOPBACK, start_server
from autonav.world import World

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

# The top-level groups of the twin's scene (each gets the framing offset; see TwinView.frame_camera).
SCENE_GROUPS = ("world", "plan", "robot", "magnet", "arm", "xray", "centerline", "scale")
# The groups that move with the phantom in the follow-robot view (the X-ray panel and the
# scale bar stay put beside the window).
MOVING_GROUPS = ("world", "plan", "robot", "magnet", "arm", "centerline")

# Colours (0xRRGGBB).
LUMEN = 0x3A8DDE
BLOCK = 0xCCCCCC
START = 0x22AA22
GOAL = 0xDD3333
FIDUCIAL = 0xFFAA00
CENTERLINE = 0x111111
ROUTE = 0xFF00FF
LABEL = 0xFFFFFF
SCALE = 0xFFFFFF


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
            # Labels about 3 % of the phantom's size tall (legible in the framed view).
            self.label_height_mm = float(max(0.03 * float(np.max(hi - lo)), 1.0))
            self.offset_m = np.zeros(3)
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
        # Start and goal labels clear of the robot's ring (TwinSink) when it sits there.
        clear = 1.4 * max(
            2.0 * w.robot.radius_mm, 0.015 * float(np.max(w.lumen.mesh.bounds[1] - w.lumen.mesh.bounds[0]))
        )
        self.label("world/labels/start", "START", w.start.position_mm, START, offset_mm=clear)
        for goal in w.goals:
            self.label(f"world/labels/goals/{goal.name}", goal.name, goal.position_mm, GOAL, offset_mm=clear)
        for f in w.fiducials:
            self.label(f"world/labels/fiducials/{f.name}", f.name, f.position_mm, FIDUCIAL, offset_mm=f.diameter_mm)
        lo, hi = w.lumen.mesh.bounds
        self.scale_bar("scale", lo, hi)

    def label(
        self,
        path: str,
        text: str,
        at_mm: Iterable[float],
        color: int = LABEL,
        height_mm: float | None = None,
        offset_mm: float = 2.0,
    ) -> None:
        """Write ``text`` beside the point ``at_mm`` (mm, twin frame), facing up (+z), above the phantom.

        ``offset_mm`` moves the label's left edge right of the point, so the text does not cover it.
        """
        import meshcat.geometry as g
        import meshcat.transformations as tf

        from autonav.viz.labels import text_png

        h = self.label_height_mm if height_mm is None else float(height_mm)
        png, aspect = text_png(text, color)
        tex = g.ImageTexture(image=g.PngImage(png))
        mat = g.MeshBasicMaterial(map=tex)
        self.vis[path].set_object(g.Box([aspect * h * 1e-3, h * 1e-3, 1e-4]), mat)
        p = np.asarray(list(at_mm), float)
        top = float(self.world.lumen.mesh.bounds[1][2])
        centre = [p[0] + offset_mm + 0.5 * aspect * h, p[1] + 0.6 * h, max(p[2], top) + 1.0]
        self.vis[path].set_transform(tf.translation_matrix(np.asarray(centre) * 1e-3))

    def label_ends(self, centerline: object) -> None:
        """Label the centerline graph's branch ends that are not a named goal or the start."""
        named = [np.asarray(self.world.start.position_mm, float)] + [
            np.asarray(g.position_mm, float) for g in self.world.goals
        ]
        graph = centerline.graph  # type: ignore[attr-defined]
        for n, d in graph.nodes(data=True):
            if d.get("kind") != "end":
                continue
            p = np.asarray(d["position_mm"], float)
            # Goals sit a little inside their branch's end: within a few radii is the same place.
            size = float(np.max(np.ptp(self.world.lumen.mesh.bounds, axis=0)))
            near = max(4.0 * float(d.get("radius_mm", 1.0)), 0.06 * size)
            if any(float(np.linalg.norm(p - q)) < near for q in named):
                continue
            self.label(f"centerline/labels/end{n}", f"end {n}", p, 0xDDDDDD)

    def scale_bar(self, path: str, lo_mm: NDArray[np.float64], hi_mm: NDArray[np.float64]) -> None:
        """A bar of a round length (1, 2 or 5 x 10^k mm) with its length written, below the box's lower-left corner."""
        from autonav.viz.labels import length_text, scale_bar_length_mm

        lo, hi = np.asarray(lo_mm, float), np.asarray(hi_mm, float)
        ext = hi - lo
        size = float(max(ext[0], ext[1]))
        length = scale_bar_length_mm(size)
        h = min(self.label_height_mm, 0.04 * size)  # legible in a small (follow) window too
        y = lo[1] - 0.06 * size
        z = hi[2] + 1.0
        r = min(1.5 * self.line_radius_mm, 0.004 * size)
        bar = np.array([[lo[0], y, z], [lo[0] + length, y, z]])
        self.polyline(f"{path}/bar", bar, SCALE, radius_mm=r)
        for i, x in enumerate((lo[0], lo[0] + length)):  # end ticks
            tick = np.array([[x, y - 0.3 * h, z], [x, y + 0.3 * h, z]])
            self.polyline(f"{path}/tick{i}", tick, SCALE, radius_mm=r)
        self.label(
            f"{path}/text", length_text(length), [lo[0] + length, y - 0.6 * h, z], SCALE, height_mm=h, offset_mm=0.1 * h
        )

    def frame_camera(self, bounds_mm: NDArray[np.float64] | None = None, shift: bool = True) -> float:
        """Frame the phantom (or ``bounds_mm``, (2, 3) mm) in a top view, +y up: the clinician's view.

        meshcat's orbit controls always turn about the scene origin, and moving the camera's
        group does not move that target (a page of the aorta, 250 mm from the origin, was
        blank). So the drawing is shifted instead: every top-level group of the twin gets the
        translation that puts the framed box's centre at the origin, and the camera looks down
        at it from a height that fits the box in the view. With ``shift`` False the groups stay
        where they are (the follow-robot view moves them itself) and only the height is set.

        Returns
        -------
        float
            The camera's height above the (shifted) origin, m: it looks straight down at it.
        """
        lo, hi = (np.asarray(bounds_mm, float) if bounds_mm is not None else self.world.lumen.mesh.bounds) * 1e-3
        if shift:
            self.shift(-0.5 * (lo + hi))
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
        return height

    def shift(self, offset_m: NDArray[np.float64], groups: Iterable[str] = SCENE_GROUPS) -> None:
        """Translate the scene's top-level ``groups`` by ``offset_m`` (3,) m (meshcat's frame)."""
        import meshcat.transformations as tf

        self.offset_m = np.asarray(offset_m, float)
        for group in groups:
            self.vis[group].set_transform(tf.translation_matrix(self.offset_m))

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
TRAIL = 0x00D8F0
MARKER = 0xFFE000


def ring_mesh(r_in_mm: float, r_out_mm: float, sides: int = 48) -> tuple[FloatArray, IntArray]:
    """A flat ring in the xy plane about the origin: (vertices (2 sides, 3) mm, faces (4 sides, 3)).

    Both windings, so it shows from above and below (three.js culls back faces).
    """
    a = 2 * np.pi * np.arange(sides) / sides
    c, s = np.cos(a), np.sin(a)
    v = np.vstack(
        [
            np.column_stack([r_in_mm * c, r_in_mm * s, np.zeros(sides)]),
            np.column_stack([r_out_mm * c, r_out_mm * s, np.zeros(sides)]),
        ]
    )
    i = np.arange(sides)
    j = (i + 1) % sides
    f = np.vstack([np.column_stack([i, j, sides + j]), np.column_stack([i, sides + j, sides + i])])
    return v, np.vstack([f, f[:, ::-1]]).astype(np.int64)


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

    Draws the twin (semi-transparent) with labels and a scale bar, the centerline graph, the
    route and goal, the robot estimate (see-through) with its uncertainty (2-sigma ellipsoid,
    drawn at least the robot's size) and the truth (solid), the trail, the magnet with its spin
    axis, the field's rotation axis at the robot and the magnet-to-robot line, and the latest
    X-ray frame on a panel beside the twin with the seed's three speeds, the frame rate, the
    latency and the magnet's distance written under it.

    Parameters
    ----------
    record : path or None
        Write a self-contained HTML replay here when the run ends: the scene animated in
        simulated time (robot, truth, uncertainty, trail so far, magnet and field axis) with the
        X-ray frame of each moment and a clock on a panel beside it. It plays on opening;
        ``FILE#t=12.5`` opens it paused at 12.5 s.
    image_every : int
        Send the live X-ray panel every this many frames (PNG encoding costs a few ms).
    view : TwinView or None
        An existing view to draw into (its server is reused).
    host : str
        The address a new view's server binds.
    show_reach : bool
        Draw the arm's reach (a wireframe sphere of the reach radius around its base).
    follow : bool
        Keep the robot at the centre of a close view (for robots too small to see in the
        whole phantom): a window of ``follow_window_mm`` moves with the estimate.
    follow_window_mm : float or None
        The follow view's width, mm (default: 30 robot radii, at least 20 mm).
    replay : FrameStoreSettings or None
        How many X-ray frames the replay keeps, and how finely.
    """

    # The replay's animation clock: keyframes at simulated time x this rate, so its seconds
    # are the run's seconds.
    ANIM_FPS = 30
    # The replay's trail is cut into at most this many pieces, each shown once its end is reached.
    TRAIL_PIECES = 300

    def __init__(
        self,
        world: World,
        record: str | None = None,
        image_every: int = 3,
        view: TwinView | None = None,
        host: str = LOOPBACK,
        show_reach: bool = False,
        follow: bool = False,
        follow_window_mm: float | None = None,
        replay: object | None = None,
    ) -> None:
        from autonav.errors import SettingsError
        from autonav.viz.replay import FrameStore, FrameStoreSettings

        if follow_window_mm is not None and not (1.0 <= float(follow_window_mm) <= 1e4):
            raise SettingsError(f"follow_window_mm must be in [1, 10000] mm, got {follow_window_mm}")
        if replay is not None and not isinstance(replay, FrameStoreSettings):
            raise SettingsError("replay must be a FrameStoreSettings")
        self.view = view or TwinView(world, host=host)
        self.world = world
        self.show_reach = show_reach
        self.follow = bool(follow)
        self.follow_window_mm = float(
            follow_window_mm if follow_window_mm is not None else max(20.0, 30.0 * world.robot.radius_mm)
        )
        self.vis = self.view.vis
        self.record = record
        self.image_every = max(1, int(image_every))
        self._trail: list[NDArray[np.float64]] = []
        self._trail_t: list[float] = []
        self._k = 0
        self._last_imaged: Any = None  # the latest record with an X-ray frame (a FrameRecord)
        self._anim: object | None = None
        self._store = FrameStore(replay) if record else None
        self._fps = world.imaging.pulse_rate_pps  # replaced by the measured frame rate once frames arrive
        self._t_last: float | None = None
        self._panel_pose: NDArray[np.float64] | None = None
        self._two_sigma_mm = np.zeros(3)
        self._branches: Any = None  # the world's BranchIndex, from start()
        self._named: dict[str, NDArray[np.float64]] = {}
        self._min_sd_mm = 0.5 * world.robot.radius_mm
        self._centre_mm: NDArray[np.float64] | None = None
        # The trail over the route it follows (thicker), so progress along the route shows.
        self._trail_r = 2.0 * self.view.line_radius_mm
        self.html_path: str | None = None
        self.replay_camera: tuple[NDArray[np.float64], float] | None = None

    @property
    def url(self) -> str:
        return self.view.url

    def start(self, world: World, route: object, calibration: object) -> None:
        import meshcat.geometry as g
        import meshcat.transformations as tf

        from autonav.episode.assets import WorldAssets, centerline_for

        cl = centerline_for(world)
        self._branches = WorldAssets.of(world).branch_index
        self._named = {world.start.name: np.asarray(world.start.position_mm, float)} | {
            g_.name: np.asarray(g_.position_mm, float) for g_ in world.goals
        }
        for i, (_, _, d) in enumerate(cl.graph.edges(data=True)):
            self.view.polyline(f"plan/centerline/{i}", d["points_mm"], CENTERLINE)
        self.view.label_ends(cl)
        r = world.robot.radius_mm
        # The estimate see-through and a little larger than the robot, the truth solid inside it:
        # both stay visible when they agree (the opaque estimate used to hide the truth).
        self.vis["robot/estimate"].set_object(
            g.Sphere(1.3 * r * 1e-3),
            g.MeshLambertMaterial(color=ESTIMATE, opacity=0.35, transparent=True),
        )
        self.vis["robot/uncertainty"].set_object(
            g.Sphere(1e-3), g.MeshLambertMaterial(color=ESTIMATE, opacity=0.2, transparent=True)
        )
        self.vis["robot/truth"].set_object(g.Sphere(r * 1e-3), g.MeshLambertMaterial(color=TRUTH))
        # A ring around the robot, 1.5 % of the phantom's size: a 1.5 mm helix is a few pixels
        # in the whole-phantom view, the ring finds it (in the top view it circles the robot).
        lo, hi = world.lumen.mesh.bounds
        ring_r = max(2.0 * r, 0.015 * float(np.max(hi - lo)))
        if self.follow:
            ring_r = max(2.0 * r, 0.04 * self.follow_window_mm)
        rv, rf = ring_mesh(ring_r, 1.3 * ring_r)
        self.vis["robot/marker"].set_object(g.TriangularMeshGeometry(rv * 1e-3, rf), g.MeshBasicMaterial(color=MARKER))
        # The field's rotation axis at the robot (what the helix turns about), 6 radii long.
        self.vis["robot/field"].set_object(
            g.Cylinder(6.0 * r * 1e-3, 0.15 * r * 1e-3), g.MeshLambertMaterial(color=AXIS)
        )
        m = world.magnet
        # See-through: above the phantom in the top view, an opaque magnet hid the robot.
        self.vis["magnet/body"].set_object(
            g.Cylinder(m.length_mm * 1e-3, 0.5 * m.diameter_mm * 1e-3),
            g.MeshLambertMaterial(color=MAGNET, opacity=0.3, transparent=True),
        )
        self.vis["magnet/axis"].set_object(
            g.Cylinder(1.6 * m.length_mm * 1e-3, 1.5e-3), g.MeshLambertMaterial(color=AXIS)
        )
        # Magnet to robot: a unit-length (1 mm) rod stretched along the line each frame.
        self.vis["magnet/link"].set_object(
            g.Cylinder(1e-3, 0.5 * self.view.line_radius_mm * 1e-3),
            g.MeshLambertMaterial(color=MAGNET, opacity=0.6, transparent=True),
        )
        lim = world.arm
        if self.show_reach:  # off by default: the 800 mm sphere filled the view
            self.vis["arm/reach"].set_object(
                g.Sphere(lim.reach_mm * 1e-3),
                g.MeshBasicMaterial(color=0x999999, wireframe=True, opacity=0.15, transparent=True),
            )
            self.vis["arm/reach"].set_transform(tf.translation_matrix(np.asarray(lim.base_mm, float) * 1e-3))
        lo, hi = world.lumen.mesh.bounds
        if self.follow:
            # The window is centred on the origin (the scene moves under it); panel and scale
            # bar are drawn for the window and stay put.
            half = 0.5 * self.follow_window_mm
            lo = np.array([-half, -half, lo[2]])
            hi = np.array([half, half, hi[2]])
            self.vis["scale"].delete()
            self.view.scale_bar("scale", lo, hi)
            self.view.shift(np.zeros(3), groups=("xray", "scale"))
        # The X-ray panel: beside the twin (above it in the top view), facing up (+z), as wide as the phantom.
        width = float(hi[0] - lo[0]) * 1e-3
        self._panel_size = (width, width * 0.75)
        centre = [0.5 * (lo[0] + hi[0]) * 1e-3, (hi[1] * 1e-3) + 0.6 * width + 0.02, 0.5 * (lo[2] + hi[2]) * 1e-3]
        if self.follow:
            centre[1] = hi[1] * 1e-3 + 0.6 * width + 0.1 * width
        self._panel_pose = tf.translation_matrix(centre)
        # Frame the phantom (or the follow window) and the panel together.
        panel_hi = 1e3 * (np.array(centre) + [0.5 * width, 0.5 * width * 0.9, 0.0])
        self._live_bounds = np.vstack([lo, np.maximum(hi, panel_hi)])
        self.view.frame_camera(self._live_bounds, shift=not self.follow)
        if self.follow:
            self._follow(np.asarray(world.start.position_mm, float))
        if self.record:
            from meshcat.animation import Animation

            self._anim = Animation(default_framerate=self.ANIM_FPS)
        self._draw_route(route)

    def _follow(self, p_mm: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
        """Move the phantom so that ``p_mm`` is at the centre of the follow view; the groups' transforms."""
        import meshcat.transformations as tf

        self._centre_mm = np.asarray(p_mm, float)
        T = tf.translation_matrix(-self._centre_mm * 1e-3)
        for group in MOVING_GROUPS:
            self.vis[group].set_transform(T)
        return {group: T for group in MOVING_GROUPS}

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

    def _readout(self, rec: object) -> str:
        """The moment's figures in words (for the live panel and the replay's)."""
        step = rec.step  # type: ignore[attr-defined]
        truth = getattr(rec, "frame_truth", None) or rec.truth  # type: ignore[attr-defined]
        v = rec.velocities_mm_s  # type: ignore[attr-defined]
        s2 = self._two_sigma_mm
        d_mm = float(np.linalg.norm(truth.arm.position_mm - truth.robot_position_mm))
        est = step.estimate
        where = ""
        if est.valid and self._branches is not None:
            # Single-plane X-ray sees x and y; the depth comes from the lumen (its 2-sigma here).
            b = self._branches.branch_of(est.position_mm)
            on = "a junction" if b is None else f"branch {self._branches.label(b, self._named)}"
            where = f"depth z {est.position_mm[2]:.1f} +- {s2[2]:.1f} mm, on {on}\n"
        return (
            where + f"speed {v.get('instant_mm_s', 0):.2f} mm/s (1 s {v.get('avg_1s_mm_s', 0):.2f}, "
            f"10 s {v.get('avg_10s_mm_s', 0):.2f})\n"
            f"2-sigma {s2[0]:.2f} x {s2[1]:.2f} x {s2[2]:.2f} mm   {self._fps:.1f} fps   "
            f"{step.timings_ms['total']:.1f} ms\n"
            f"magnet {d_mm:.0f} mm from the robot, {truth.arm.frequency_hz:.1f} Hz, "
            f"field {truth.b_min_mT:.1f} mT\n"
            f"{step.status[:60]}"
        )

    def _panel_image(self, rec: object) -> NDArray[np.uint8] | None:
        """The frame in colour with the detection's box (None without a frame)."""
        import cv2

        fr = rec.frame  # type: ignore[attr-defined]
        if fr is None:
            return None
        img = np.asarray(cv2.cvtColor(np.asarray(fr.image), cv2.COLOR_GRAY2BGR), np.uint8)
        loc = rec.step.localization  # type: ignore[attr-defined]
        if loc is not None and loc.detection.bbox_px is not None:
            x0, y0, x1, y1 = (int(round(v)) for v in loc.detection.bbox_px)
            cv2.rectangle(img, (x0, y0), (x1, y1), (0, 200, 255), 1)
        return img

    def _panel(self, rec: object, img: NDArray[np.uint8] | None, text: str) -> None:
        import cv2
        import meshcat.geometry as g

        if img is None:
            return
        lines = text.split("\n")
        line_h = 22
        hud = np.full((line_h * len(lines) + 10, img.shape[1], 3), 30, np.uint8)
        t = rec.step.time_s  # type: ignore[attr-defined]
        for i, line in enumerate([f"t {t:.2f} s   " + lines[0]] + lines[1:]):
            cv2.putText(hud, line, (6, 20 + line_h * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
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

        from autonav.control.actuation import current_field_axis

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
        scales: dict[str, list[float]] = {}
        if est.valid:
            poses["robot/estimate"] = tf.translation_matrix(est.position_mm * 1e-3)
            sd = np.sqrt(np.clip(np.diag(est.covariance_mm2), 1e-6, None))
            self._two_sigma_mm = 2.0 * sd
            # 2-sigma, drawn at least as large as the robot (a 0.06 mm ellipsoid was invisible);
            # the real size is written on the X-ray panel.
            scale = np.maximum(2.0 * sd, 2.0 * self._min_sd_mm)  # the unit sphere is 1 mm
            T = tf.translation_matrix(est.position_mm * 1e-3)
            T[:3, :3] = np.diag(scale)
            poses["robot/uncertainty"] = T
            scales["robot/uncertainty"] = [float(x) for x in scale]
            self._trail.append(est.position_mm.copy())
            self._trail_t.append(float(step.time_s))
        p = np.asarray(truth.robot_position_mm, float)
        poses["robot/truth"] = tf.translation_matrix(p * 1e-3)
        poses["robot/marker"] = poses["robot/truth"]
        arm = truth.arm
        poses["magnet/body"] = _axis_transform(arm.position_mm, arm.axis)
        poses["magnet/axis"] = _axis_transform(arm.position_mm, arm.axis)
        poses["robot/field"] = _axis_transform(p, current_field_axis(p, arm))
        link = p - np.asarray(arm.position_mm, float)
        T = _axis_transform(0.5 * (p + np.asarray(arm.position_mm, float)), link)
        length = max(float(np.linalg.norm(link)), 1e-3)
        T[:3, 1] *= length  # the rod is 1 mm long along its y axis
        poses["magnet/link"] = T
        scales["magnet/link"] = [1.0, length, 1.0]
        if self.follow:
            centre = est.position_mm if est.valid else self._centre_mm
            if centre is not None:
                poses.update(self._follow(centre))
        for path, T in poses.items():
            if path not in MOVING_GROUPS:  # the groups were moved by _follow
                self.vis[path].set_transform(T)
        if self._anim is not None:
            k = int(round(step.time_s * self.ANIM_FPS))
            with self._anim.at_frame(self.vis, k) as af:  # type: ignore[attr-defined]
                for path, T in poses.items():
                    af[path].set_transform(T)  # position and rotation (meshcat drops the scale)
                for path, sc in scales.items():
                    af[path].set_property("scale", "vector3", sc)
        keep = self._store is not None and self._store.wants(step.time_s)
        live = self._k % self.image_every == 0
        if getattr(rec, "frame", None) is not None:
            self._last_imaged = rec
        if keep or live:
            text, img = self._readout(rec), self._panel_image(rec)
            held = self._last_imaged
            if img is None and held is not None:
                # A dropped frame: the monitor keeps the last image (fluoroscopy's last-image hold).
                img = self._panel_image(held)
                text += f"\nframe dropped: last image held (from t = {held.step.time_s:.2f} s)"
            if keep and self._store is not None:
                self._store.add(step.time_s, img, text)
            if live:
                self._panel(rec, img, text)
        if live:
            if len(self._trail) >= 2:
                self.view.polyline("robot/trail", np.array(self._trail), TRAIL, radius_mm=self._trail_r)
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

    def _trail_pieces(self) -> None:
        """The trail cut into pieces, each shown from the moment its last point was reached."""
        if self._anim is None or len(self._trail) < 2:
            return
        pts = np.array(self._trail)
        ts = np.array(self._trail_t)
        n = len(pts)
        cuts = np.unique(np.linspace(0, n - 1, min(self.TRAIL_PIECES, n - 1) + 1).round().astype(int))
        self.vis["robot/trail"].delete()
        for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
            path = f"robot/trail/{i}"
            self.view.polyline(path, pts[a : b + 1], TRAIL, radius_mm=self._trail_r)
            k = int(round(ts[b] * self.ANIM_FPS))
            with self._anim.at_frame(self.vis, 0) as af:  # type: ignore[attr-defined]
                af[path].set_property("visible", "boolean", False)
            with self._anim.at_frame(self.vis, max(k, 1)) as af:  # type: ignore[attr-defined]
                af[path].set_property("visible", "boolean", True)

    def _finish(self) -> None:
        if len(self._trail) >= 2:
            self.view.polyline("robot/trail", np.array(self._trail), TRAIL, radius_mm=self._trail_r)
        if not self.record:
            return
        from autonav.fileio import write_text_atomic
        from autonav.viz.replay import replay_html

        self._trail_pieces()
        if self._anim is not None:
            # Plays on opening, once (it did not play until Controls -> Animations -> play).
            self.vis.set_animation(self._anim, play=True, repetitions=1)
        # The replay shows the X-ray frame of each moment on its own panel (bottom left): the
        # 3-D panel (the last frame) is hidden, and the phantom framed to the right of the panel.
        self.vis["xray/panel"].set_property("visible", False)
        if not self.follow:
            lo, hi = self.world.lumen.mesh.bounds
            width = float(hi[0] - lo[0])
            height = self.view.frame_camera(np.vstack([lo - [0.8 * width, 0.0, 0.0], hi]))
        else:
            half = 0.5 * self.follow_window_mm
            height = self.view.frame_camera(np.array([[-2.6 * half, -half, -half], [half, half, half]]), shift=False)
        # Where the replay's camera is (its groups' offset and the height above it, m), for tests.
        self.replay_camera = (self.view.offset_m.copy(), height)
        html = self.view.static_html()
        frames = self._store.frames if self._store is not None else ()
        duration = self._t_last if self._t_last is not None else 0.0
        write_text_atomic(self.record, replay_html(html, frames, duration))
        self.html_path = str(self.record)
        # The live view goes back to its own framing, with its panel.
        self.vis["xray/panel"].set_property("visible", True)
        self.view.frame_camera(self._live_bounds, shift=not self.follow)
