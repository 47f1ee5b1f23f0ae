"""Contact with the lumen wall, read from the lumen's geometry (shared by the simulator and the controllers).

:class:`WallField` is the signed wall distance and inward normal at a point, fast enough
for the simulator's hot loop. :class:`ContactModel` answers the controllers' question: which
wall does the load (submerged weight plus the magnet's pull) press the robot onto at this
position, and what is its normal? It follows the load's line from the robot to the wall
(marching on the distance field) and takes the exact face there that faces the load. In a
flat phantom lying in z = 0 with the magnet below, that is the floor, (0, 0, 1); in a vessel
it is whatever wall lies below (or towards the magnet); with no load, or no wall along the
load, there is no contact. The controllers move the robot in the plane normal to the load
(:attr:`~autonav.messages.Contact.support_normal`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

from autonav.control import magnetics as mg
from autonav.control.robots import RobotParams
from autonav.errors import SettingsError
from autonav.geometry import LumenGeometry, surface_samples
from autonav.messages import NO_CONTACT, Contact

FloatArray = NDArray[np.float64]


def nearby_faces(
    geo: LumenGeometry, faces_of: NDArray[np.int64], q: FloatArray, probes: FloatArray
) -> tuple[NDArray[np.int64], FloatArray]:
    """Mesh faces of the wall samples nearest ``probes`` (m, 3), and the closest point of each to ``q``, mm.

    A wall sample every half voxel or less: the face nearest a probe is among its 8 samples'.
    """
    _, js = geo.wall_tree.query(probes, k=8)
    faces = np.unique(np.asarray(faces_of)[np.ravel(js)])
    cps = trimesh.triangles.closest_point(geo.lumen.mesh.triangles[faces], np.repeat(q[None], len(faces), axis=0))
    return faces, cps


class WallField:
    """Signed wall distance (mm, positive inside) and unit inward normal at one point.

    Hot loop, so plain floats. Far from the wall: trilinear interpolation of the SDF. Within
    ``near_mm`` of it, where the trilinear field rounds concave corners (floor meets wall) by
    up to a quarter voxel, the nearest of the wall tangent planes stored at the eight corners
    of the point's voxel (:meth:`LumenGeometry.wall_planes`): exact at flat walls and in
    concave corners, on the safe side at convex edges. Where a corner lies outside the lumen
    (the wall runs through the voxel, or a neighbouring channel is that close), the nearest
    wall sample from the k-d tree is used instead.

    A stored plane is that of the face nearest to a *corner*; at the point it can belong to a
    small face that ends before it (the tilted faces at the joints of a tube built from pieces)
    and read a wall that is not there. Where the nearest plane lies more than
    ``PHANTOM_SHARE`` of a voxel inside the trilinear field (which reads the real wall to
    within about a quarter voxel, and never farther in at a convex edge), the distance to the
    mesh's own faces near the point decides.
    """

    PHANTOM_SHARE = 0.1

    def __init__(self, geo: LumenGeometry, near_mm: float) -> None:
        values = np.asarray(geo.sdf.values_mm)
        self.v = np.ascontiguousarray(values)
        self.h = float(geo.sdf.pitch_mm)
        # Any corner of a voxel whose trilinear value is below near_mm lies within about a
        # diagonal of it (plus the inner field's half-voxel bias).
        self.planes = geo.wall_planes(near_mm + 2.5 * self.h)
        self.ox, self.oy, self.oz = (float(x) for x in geo.sdf.origin_mm)
        self.nx, self.ny, self.nz = (int(n) - 2 for n in values.shape)
        self.near_mm = float(near_mm)
        self.tree = geo.wall_tree
        self.wall = np.asarray(geo.wall_points_mm)
        self._geo = geo
        self._faces_of: NDArray[np.int64] | None = geo.wall_faces
        self._phantom_mm = self.PHANTOM_SHARE * self.h

    def __call__(self, x: float, y: float, z: float) -> tuple[float, float, float, float]:
        """(d, n_x, n_y, n_z) at the point (x, y, z), mm, twin frame."""
        # The simulator's hot loop: the interpolation is inlined here (see :meth:`trilinear`).
        h = self.h
        u, v_, w = (x - self.ox) / h, (y - self.oy) / h, (z - self.oz) / h
        i = min(max(int(math.floor(u)), 0), self.nx)
        j = min(max(int(math.floor(v_)), 0), self.ny)
        k = min(max(int(math.floor(w)), 0), self.nz)
        fx = min(max(u - i, 0.0), 1.0)
        fy = min(max(v_ - j, 0.0), 1.0)
        fz = min(max(w - k, 0.0), 1.0)
        c000, c001, c010, c011, c100, c101, c110, c111 = self.v[i : i + 2, j : j + 2, k : k + 2].ravel().tolist()
        gx_, gy_, gz_ = 1 - fx, 1 - fy, 1 - fz
        c00 = c000 * gx_ + c100 * fx
        c01 = c001 * gx_ + c101 * fx
        c10 = c010 * gx_ + c110 * fx
        c11 = c011 * gx_ + c111 * fx
        c0 = c00 * gy_ + c10 * fy
        c1 = c01 * gy_ + c11 * fy
        d = c0 * gz_ + c1 * fz
        if d < self.near_mm:
            near = self._nearest_plane(i, j, k, x, y, z)
            if near is None:
                return self._exact(x, y, z, d)
            if near[0] < d - self._phantom_mm and d > 0:
                faces = self._face_distance(x, y, z)
                if faces is not None and faces[0] > near[0]:
                    return faces
            return near
        dx = ((c100 - c000) * gy_ + (c110 - c010) * fy) * gz_ + ((c101 - c001) * gy_ + (c111 - c011) * fy) * fz
        dy = (c10 - c00) * gz_ + (c11 - c01) * fz
        dz = c1 - c0
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n > 0:
            return d, dx / n, dy / n, dz / n
        return d, 0.0, 0.0, 0.0

    def trilinear(self, x: float, y: float, z: float) -> float:
        """The trilinear SDF at (x, y, z), mm (no near-wall planes: for following a line to a wall)."""
        h = self.h
        u, v_, w = (x - self.ox) / h, (y - self.oy) / h, (z - self.oz) / h
        i = min(max(int(math.floor(u)), 0), self.nx)
        j = min(max(int(math.floor(v_)), 0), self.ny)
        k = min(max(int(math.floor(w)), 0), self.nz)
        fx = min(max(u - i, 0.0), 1.0)
        fy = min(max(v_ - j, 0.0), 1.0)
        fz = min(max(w - k, 0.0), 1.0)
        c = self.v[i : i + 2, j : j + 2, k : k + 2]
        c = c[0] * (1 - fx) + c[1] * fx
        c = c[0] * (1 - fy) + c[1] * fy
        return float(c[0] * (1 - fz) + c[1] * fz)

    def _nearest_plane(
        self, i: int, j: int, k: int, x: float, y: float, z: float
    ) -> tuple[float, float, float, float] | None:
        """Lowest signed distance of (x, y, z) from the planes at the corners of voxel (i, j, k),
        and that plane's normal; None when a corner is outside the lumen."""
        best = math.inf
        bn = (0.0, 0.0, 0.0)
        for a, b, c, off in self.planes[i : i + 2, j : j + 2, k : k + 2].reshape(8, 4).tolist():
            if off == -math.inf:
                return None
            e = a * x + b * y + c * z - off
            if e < best:
                best, bn = e, (a, b, c)
        n = math.sqrt(bn[0] * bn[0] + bn[1] * bn[1] + bn[2] * bn[2])
        return best, bn[0] / n, bn[1] / n, bn[2] / n

    def _face_distance(self, x: float, y: float, z: float) -> tuple[float, float, float, float] | None:
        """Distance (mm) from a point inside the lumen to the nearest mesh face around it, and the inward normal.

        The faces are those of the wall samples nearest the point (:func:`nearby_faces`); None
        when the geometry has no face per sample.
        """
        if self._faces_of is None:
            return None
        q = np.array([x, y, z])
        _, cps = nearby_faces(self._geo, self._faces_of, q, q[None])
        dd = np.linalg.norm(cps - q, axis=1)
        b = int(np.argmin(dd))
        if dd[b] <= 1e-9:
            return None
        v = (q - cps[b]) / dd[b]
        return float(dd[b]), float(v[0]), float(v[1]), float(v[2])

    def _exact(self, x: float, y: float, z: float, d_trilinear: float) -> tuple[float, float, float, float]:
        dist, (wx, wy, wz) = self.nearest_sample(x, y, z)
        vx, vy, vz = (x - wx, y - wy, z - wz) if d_trilinear >= 0 else (wx - x, wy - y, wz - z)
        nv = math.sqrt(vx * vx + vy * vy + vz * vz)
        if nv > 1e-12:
            return (dist if d_trilinear >= 0 else -dist), vx / nv, vy / nv, vz / nv
        return d_trilinear, 0.0, 0.0, 0.0

    def support(
        self, x: float, y: float, z: float, dx: float, dy: float, dz: float
    ) -> tuple[float, float, float, float] | None:
        """The wall a probe from (x, y, z) to (x + dx, y + dy, z + dz) comes nearest to or enters.

        Uses the tangent planes of the voxel around (x, y, z) (the robot's centre), evaluated
        at the probe's end: (signed distance of the end from that wall, mm; its inward normal).
        None when a corner of that voxel is outside the lumen (then ask the k-d tree).
        """
        h = self.h
        i = min(max(int(math.floor((x - self.ox) / h)), 0), self.nx)
        j = min(max(int(math.floor((y - self.oy) / h)), 0), self.ny)
        k = min(max(int(math.floor((z - self.oz) / h)), 0), self.nz)
        return self._nearest_plane(i, j, k, x + dx, y + dy, z + dz)

    def nearest_sample(self, x: float, y: float, z: float) -> tuple[float, tuple[float, float, float]]:
        """Distance to the nearest wall sample, mm, and the sample."""
        dist, idx = self.tree.query((x, y, z))
        wx, wy, wz = self.wall[idx].tolist()
        return float(dist), (wx, wy, wz)


def load_N(
    robot: RobotParams,
    fluid_density_kg_m3: float,
    magnet_moment_A_m2: float,
    magnet_offset_mm: FloatArray,
    spin_axis: FloatArray,
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0),
) -> FloatArray:
    """The load on the robot, N, twin frame: submerged weight plus the spinning magnet's cycle-averaged pull.

    ``magnet_offset_mm`` (3,): the magnet's centre minus the robot's, mm; ``spin_axis`` (3,):
    the magnet's spin axis (unit). No pull with the magnet at the robot's centre.
    """
    off = np.asarray(magnet_offset_mm, float)
    weight = robot.submerged_weight_N(fluid_density_kg_m3) * np.asarray(gravity, float)
    if not float(np.linalg.norm(off)) > 0:
        return np.asarray(weight, float)
    pull = np.asarray(
        mg.mean_attractive_force(magnet_moment_A_m2, robot.moment_A_m2, -off * 1e-3, np.asarray(spin_axis, float)),
        dtype=float,
    ).ravel()
    return np.asarray(weight + pull, float)


def load_direction(
    robot: RobotParams,
    fluid_density_kg_m3: float,
    magnet_moment_A_m2: float,
    magnet_offset_mm: FloatArray,
    gravity: tuple[float, float, float] = (0.0, 0.0, -1.0),
) -> FloatArray | None:
    """Unit direction of the load on the robot with the magnet at ``magnet_offset_mm`` from it.

    The load (:func:`load_N`) with the magnet's spin axis along the offset, the controllers'
    nominal placement. None when weight and pull cancel (no load: nothing presses the robot on
    a wall).
    """
    off = np.asarray(magnet_offset_mm, float)
    r = float(np.linalg.norm(off))
    load = load_N(robot, fluid_density_kg_m3, magnet_moment_A_m2, off, off / r if r > 0 else off, gravity)
    n = float(np.linalg.norm(load))
    if n <= 1e-15:
        return None
    u = load / n
    u[np.abs(u) < 1e-12] = 0.0  # quadrature dust off the axes: an axis-aligned load stays exactly so
    return u / float(np.linalg.norm(u))


@dataclass(frozen=True)
class ContactSettings:
    """Settings of :class:`ContactModel`.

    Attributes
    ----------
    max_gap_mm : float
        A wall farther than this along the load does not count as contact, mm.
    """

    max_gap_mm: float = 1000.0

    def __post_init__(self) -> None:
        if not self.max_gap_mm > 0:
            raise SettingsError(f"max_gap_mm must be positive, got {self.max_gap_mm}")


class ContactModel:
    """The wall the load presses the robot onto, at any position in the lumen.

    Parameters
    ----------
    geometry : LumenGeometry
    robot_radius_mm : float
    load_direction : (3,) float or None
        Unit direction of the load (:func:`load_direction`); None: no load, never in contact.
    settings : ContactSettings, optional
    """

    def __init__(
        self,
        geometry: LumenGeometry,
        robot_radius_mm: float,
        load_direction: FloatArray | None,
        settings: ContactSettings | None = None,
    ) -> None:
        self.s = settings or ContactSettings()
        self.load_direction = None if load_direction is None else np.asarray(load_direction, float)
        self.robot_radius_mm = float(robot_radius_mm)
        # The simulator's near-wall band (robot radius + half a voxel): the tangent planes are shared.
        self._walls = WallField(geometry, self.robot_radius_mm + 0.5 * geometry.pitch_mm)
        self._min_step = 0.25 * geometry.pitch_mm
        self._geo = geometry
        if geometry.wall_faces is not None:
            self._faces_of = geometry.wall_faces
        else:
            _, self._faces_of = surface_samples(
                geometry.lumen.mesh, spacing_mm=min(geometry.pitch_mm, 0.5), return_faces=True
            )

    def at(self, p_mm: FloatArray) -> Contact:
        """The contact of a robot centred at ``p_mm`` (mm, twin frame)."""
        u = self.load_direction
        if u is None or not np.all(np.isfinite(p_mm)):
            return NO_CONTACT
        ux, uy, uz = (float(c) for c in u)
        x, y, z = (float(c) for c in p_mm)
        # March the centre along the load's line until it crosses a wall: each step is at most
        # the centre's distance to the nearest wall (the trilinear field, not the near-wall
        # planes: a plane of a curved or neighbouring wall can read negative well inside the
        # lumen), at least a quarter voxel (beside a side wall the nearest wall is not the one ahead).
        dist = self._walls.trilinear
        d = dist(x, y, z)
        if d <= 0:
            return NO_CONTACT  # the centre is not in the lumen
        gap = 0.0
        px, py, pz = x, y, z  # the last point known inside
        for _ in range(4096):
            if d <= 0:
                break
            px, py, pz = x, y, z
            step = max(d, self._min_step)
            gap += step
            if gap > self.s.max_gap_mm:
                return NO_CONTACT
            x, y, z = x + step * ux, y + step * uy, z + step * uz
            d = dist(x, y, z)
        else:
            return NO_CONTACT
        # Bisect between the last point inside and the first outside, so the wall samples around
        # the point are the supporting wall's (in a corner the side walls' crowd those farther up).
        lo, hi = np.array([px, py, pz]), np.array([x, y, z])
        for _ in range(6):  # to 1/64 of the last step: well within the wall samples' spacing
            mid = 0.5 * (lo + hi)
            if dist(*mid.tolist()) > 0:
                lo = mid
            else:
                hi = mid
        # The stored planes need the whole voxel around the point inside: a voxel diagonal back.
        hit = self._stored_plane(lo - u * (1.8 * self._geo.pitch_mm), u)
        if hit is None:
            hit = self._support(lo - u * self._min_step, u)  # a little inside: the wall's side is clear
        if hit is None:
            return NO_CONTACT
        n, c = hit
        gap = max(0.0, float(np.linalg.norm(c - np.asarray(p_mm, float))) - self.robot_radius_mm)
        return Contact(n, c, gap, -u)

    def _stored_plane(self, q: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The nearest of the tangent planes stored at the corners of ``q``'s voxel that faces the load.

        The planes are the exact faces' (:meth:`LumenGeometry.wall_planes`, shared with the
        simulator); None when a corner lies outside the lumen or none faces the load (then the
        mesh is asked, :meth:`_support`).
        """
        w = self._walls
        h = w.h
        i = min(max(int(math.floor((q[0] - w.ox) / h)), 0), w.nx)
        j = min(max(int(math.floor((q[1] - w.oy) / h)), 0), w.ny)
        k = min(max(int(math.floor((q[2] - w.oz) / h)), 0), w.nz)
        P = np.asarray(w.planes[i : i + 2, j : j + 2, k : k + 2], dtype=float).reshape(8, 4)
        if not np.all(np.isfinite(P[:, 3])):
            return None
        n = P[:, :3]
        facing = n @ u < -0.1
        if not facing.any():
            return None
        e = n @ q - P[:, 3]
        e = np.where(facing, np.abs(e), np.inf)
        b = int(np.argmin(e))
        nb = n[b] / float(np.linalg.norm(n[b]))
        return nb, q - (float(nb @ q) - P[b, 3]) * nb

    def _support(self, q: FloatArray, u: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """The wall facing the load nearest to ``q``: its inward unit normal and the closest point on it, mm.

        Candidate faces are those of the nearest wall samples; only faces whose inward normal
        (towards ``q``) opposes the load can carry it (in a corner the side wall is as near as the floor). On
        a face's interior the face's own normal is returned (exact for flat floors), at an
        edge the radial direction.
        """
        geo = self._geo
        # Samples near q and near where the load's line leaves it (in a corner the side walls'
        # samples crowd out the floor's around q itself).
        probe = np.vstack([q, q + u * (1.5 * self._geo.pitch_mm)])
        faces, cps = nearby_faces(geo, self._faces_of, q, probe)
        # Each face's normal turned to q's side of its plane (q is inside: that is the inward
        # side), so the answer does not depend on the mesh's winding.
        fn = np.asarray(geo.lumen.mesh.face_normals[faces], float)
        side = np.einsum("ij,ij->i", q[None] - cps, fn)
        face_in = np.where((side > 0)[:, None], fn, -fn)
        facing = face_in @ u < -0.1
        if not facing.any():
            return None
        faces, face_in, cps = faces[facing], face_in[facing], cps[facing]
        dd = np.linalg.norm(cps - q, axis=1)
        k = int(np.argmin(dd))
        c, n = cps[k], face_in[k]
        if dd[k] > 1e-6:
            radial = (q - c) / dd[k]
            if 0 < float(radial @ n) < 1.0 - 1e-9:  # at an edge or vertex: radial
                n = radial
        return n, c
