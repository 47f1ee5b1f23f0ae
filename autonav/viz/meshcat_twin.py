"""The virtual twin in meshcat: a display sink at the edge of the system.

Nothing in the core imports this module; the CLI hands it what to draw. The
meshcat server is started as a subprocess bound to 127.0.0.1 only.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Iterable

import numpy as np
import trimesh
from numpy.typing import NDArray

from autonav.world import World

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
    """

    def __init__(self, world: World) -> None:
        import meshcat

        # meshcat prints its URL on start-up; keep library output clean (stdout may carry JSON).
        with contextlib.redirect_stdout(io.StringIO()):
            self.vis = meshcat.Visualizer()
        self.world = world
        self._draw_world()

    @property
    def url(self) -> str:
        return str(self.vis.url())

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.vis.window.server_proc.kill()
            self.vis.window.server_proc.wait(timeout=5)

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

    def polyline(self, path: str, points_mm: NDArray[np.float64], color: int = CENTERLINE) -> None:
        """Draw a polyline, (n, 3) mm, twin frame."""
        import meshcat.geometry as g

        pts = np.asarray(points_mm, float).T * 1e-3
        self.vis[path].set_object(g.Line(g.PointsGeometry(pts), g.LineBasicMaterial(color=color, linewidth=2)))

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

    def static_html(self) -> str:
        """Self-contained HTML page of the current scene."""
        return str(self.vis.static_html())
