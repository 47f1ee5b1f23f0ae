"""Depth from one imaging plane, constrained by the lumen: where along the beam the robot is.

A single-plane image fixes the robot's centre to a ray. The lumen fixes it further: the centre
is at least the robot's radius from the wall, so along the ray it lies in one of a few
*chains* (intervals where the clearance is at least the radius: one per vessel the ray
crosses). The robot is denser than the fluid and the magnet pulls it, so it rests on the wall
the load presses it onto (:func:`autonav.control.contact.load_direction`): the end of its chain
that lies farthest along the load. :class:`LumenDepth` keeps to the chain the robot was in
before (it cannot pass through a wall between frames) and reports a depth variance that
follows the wall's slope under the in-plane uncertainty, the chain's length where the load
does not decide (a beam across the load), and the lumen's whole depth where the ray misses
the lumen.

:class:`BranchIndex` says which branch of the centerline graph a 3-D point is on (None inside
a junction's inscribed sphere, where either answer is right).

Anchors: Petkovic et al. 2014 (back-projection into the vessel volume, error within the local
vessel thickness); Ambrosini et al., IEEE TMI 2017 (the tip as a hidden state on the 3-D vessel
tree from monoplane frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.errors import SettingsError
from autonav.geometry import LumenGeometry
from autonav.planning.centerline import CenterlineGraph

FloatArray = NDArray[np.float64]

# |beam . load| below this: the load lies across the beam and does not say where along it
# the robot rests (a lateral view of a robot on the floor).
ALONG_BEAM_MIN = 0.3


@dataclass(frozen=True)
class Chain:
    """One interval of a ray where the robot's centre fits (clearance >= its radius).

    Attributes
    ----------
    near_mm, far_mm : (3,) float, mm, twin frame
        The chain's ends, in the beam's direction (near the source first).
    """

    near_mm: FloatArray
    far_mm: FloatArray

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(self.far_mm - self.near_mm))


def nearest_chain(chains: list[Chain], z_mm: float) -> Chain:
    """The chain holding depth ``z_mm`` (twin z, mm), else the one whose end is nearest it."""

    def gap(ch: Chain) -> float:
        a, b = sorted((float(ch.near_mm[2]), float(ch.far_mm[2])))
        return 0.0 if a <= z_mm <= b else min(abs(z_mm - a), abs(z_mm - b))

    return min(chains, key=gap)


def ray_chains(
    geometry: LumenGeometry,
    origins_mm: FloatArray,
    direction: FloatArray,
    length_mm: float,
    clearance_mm: float,
    step_mm: float | None = None,
    refine: int = 7,
) -> list[list[Chain]]:
    """The chains of parallel rays: where a centre on each keeps ``clearance_mm`` from the wall.

    Parameters
    ----------
    geometry : LumenGeometry
    origins_mm : (m, 3) or (3,) float, mm, twin frame
        Where the rays start (outside the lumen, on the source's side).
    direction : (3,) float
        The beam's direction (normalized here).
    length_mm : float
        How far the rays are followed, mm.
    clearance_mm : float
        Least distance of the centre from the wall, mm (the robot's radius).
    step_mm : float, optional
        Sample spacing, mm (default half the voxel pitch).
    refine : int
        Bisection steps on each end, on the exact wall distance; all ends of all rays at once.

    Returns
    -------
    list of list of Chain
        Per ray, its chains in the beam's order (empty where no centre on the ray fits).
    """
    org = np.atleast_2d(np.asarray(origins_mm, float))
    b = np.asarray(direction, float)
    nb = float(np.linalg.norm(b))
    if not (nb > 0 and math.isfinite(nb) and length_mm > 0) or org.shape[1] != 3:
        raise SettingsError("ray_chains needs (m, 3) origins, a finite non-zero direction and a positive length")
    b = b / nb
    h = float(step_mm) if step_mm else 0.5 * geometry.pitch_mm
    t = np.arange(0.0, length_mm + h, h)
    m, n = len(org), len(t)
    pts = (org[:, None, :] + t[None, :, None] * b[None, None, :]).reshape(-1, 3)
    d = np.asarray(geometry.sdf(pts), float)
    # The voxel field is conservative by up to half a voxel beyond three voxels from the wall
    # and rounds corners near it: within three voxels of the threshold the exact distance decides.
    band = np.abs(d - clearance_mm) < 3.0 * geometry.pitch_mm
    if band.any():
        d[band] = np.asarray(geometry.signed_distance(pts[band]), float)
    ok = (d >= clearance_mm).reshape(m, n)
    # Each chain's first and last sample inside, and the neighbours outside (bisection brackets).
    ray, inner, outer, is_start = [], [], [], []
    for r in range(m):
        row = ok[r]
        if not row.any():
            continue
        up = np.flatnonzero(np.diff(row.astype(np.int8)) == 1) + 1
        down = np.flatnonzero(np.diff(row.astype(np.int8)) == -1)
        starts = np.concatenate([[0], up]) if row[0] else up
        ends = np.concatenate([down, [n - 1]]) if row[-1] else down
        for a, z in zip(starts, ends, strict=True):
            ray += [r, r]
            inner += [t[a], t[z]]
            outer += [t[max(a - 1, 0)], t[min(z + 1, n - 1)]]
            is_start += [True, False]
    out: list[list[Chain]] = [[] for _ in range(m)]
    if not ray:
        return out
    R = np.asarray(ray)
    lo, hi = np.asarray(inner, float), np.asarray(outer, float)
    for _ in range(refine):
        mid = 0.5 * (lo + hi)
        good = np.asarray(geometry.signed_distance(org[R] + mid[:, None] * b[None]), float) >= clearance_mm
        lo = np.where(good, mid, lo)
        hi = np.where(good, hi, mid)
    tt = 0.5 * (lo + hi)
    for i in range(0, len(R), 2):
        r = int(R[i])
        out[r].append(Chain(org[r] + tt[i] * b, org[r] + tt[i + 1] * b))
    return out


class LumenDepth:
    """The robot's depth along a parallel beam from the lumen and the load (state: the chain it is in).

    Parameters
    ----------
    geometry : LumenGeometry
    robot_radius_mm : float
    start_mm : (3,) float, mm, twin frame
        Where the robot starts (known at set-up): the first chain is the one nearest it.
    load_direction : (3,) float or None
        Unit direction of the load that presses the robot on the wall (weight and the
        magnet's pull); None: no load, the robot may be anywhere in its chain.
    beam : (3,) float
        Direction of the parallel beam, source to detector (the simulator's camera: -z).
    """

    def __init__(
        self,
        geometry: LumenGeometry,
        robot_radius_mm: float,
        start_mm: FloatArray,
        load_direction: FloatArray | None = (0.0, 0.0, -1.0),  # type: ignore[assignment]
        beam: FloatArray = (0.0, 0.0, -1.0),  # type: ignore[assignment]
    ) -> None:
        if not (robot_radius_mm > 0 and math.isfinite(robot_radius_mm)):
            raise SettingsError(f"robot_radius_mm must be positive, got {robot_radius_mm}")
        s = np.asarray(start_mm, float)
        if s.shape != (3,) or not np.all(np.isfinite(s)):
            raise SettingsError("start_mm must be a finite (3,) point")
        b = np.asarray(beam, float)
        if b.shape != (3,) or not float(np.linalg.norm(b)) > 0:
            raise SettingsError("beam must be a non-zero (3,) direction")
        self.beam = b / float(np.linalg.norm(b))
        if abs(float(self.beam[2])) < 1 - 1e-9:
            raise SettingsError("LumenDepth takes the simulator's parallel beam along z")
        self.geometry = geometry
        self.radius_mm = float(robot_radius_mm)
        self.start_mm = s
        u = None if load_direction is None else np.asarray(load_direction, float)
        self.load = None if u is None or not float(np.linalg.norm(u)) > 0 else u / float(np.linalg.norm(u))
        lo, hi = geometry.lumen.mesh.bounds
        pad = 2.0 * geometry.pitch_mm
        self._z_top = float(hi[2]) + pad if self.beam[2] < 0 else float(lo[2]) - pad
        self._length = float(hi[2] - lo[2]) + 2 * pad
        self._sigma_none = max(float(hi[2] - lo[2]) / math.sqrt(12.0), 0.1)
        # The bisected ends are good to pitch / 2^7; the wall samples behind them to their spacing.
        self._sigma_end = 0.1 * geometry.pitch_mm
        self._last: tuple[tuple[float, float, float], tuple[float, float]] | None = None
        self.reset()

    def reset(self) -> None:
        """Back to the start's chain (a new run)."""
        self._z = float(self.start_mm[2])
        self._last = None

    def chains(self, x_mm: float, y_mm: float, clearance_mm: float | None = None) -> list[Chain]:
        """The chains of the beam through (x, y) (mm, twin frame)."""
        return self._chains(np.array([[x_mm, y_mm]]), clearance_mm)[0]

    def _chains(self, xy_mm: FloatArray, clearance_mm: float | None = None) -> list[list[Chain]]:
        c = self.radius_mm if clearance_mm is None else clearance_mm
        org = np.column_stack([xy_mm, np.full(len(xy_mm), self._z_top)])
        return ray_chains(self.geometry, org, self.beam, self._length, c)

    def _resting(self, ch: Chain) -> tuple[float, bool]:
        """Depth in a chain: its end along the load (True), or its middle when the load does not decide."""
        u = self.load
        if u is None or abs(float(u @ self.beam)) < ALONG_BEAM_MIN:
            return 0.5 * float(ch.near_mm[2] + ch.far_mm[2]), False
        end = ch.far_mm if float(u @ self.beam) > 0 else ch.near_mm
        return float(end[2]), True

    def __call__(self, x_mm: float, y_mm: float, sigma_xy_mm: float = 0.0) -> tuple[float, float]:
        """Depth z of the robot seen at (x, y), mm, and its standard deviation, mm.

        ``sigma_xy_mm``: the in-plane estimate's standard deviation, mm; the depth's own
        follows the wall's slope over it (four more rays, that far to each side).
        """
        key = (float(x_mm), float(y_mm), float(sigma_xy_mm))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        s = max(float(sigma_xy_mm), 0.5 * self._sigma_end)
        xy = np.array([[x_mm, y_mm], [x_mm + s, y_mm], [x_mm - s, y_mm], [x_mm, y_mm + s], [x_mm, y_mm - s]])
        rays = self._chains(xy)
        if not rays[0]:  # an in-plane error may put the centre nearer a wall than its radius
            rays = self._chains(xy, 0.0)
        if not rays[0]:
            out = (self._z, self._sigma_none)
        else:
            ch = nearest_chain(rays[0], self._z)
            z, rest = self._resting(ch)
            if not rest:
                var = ch.length_mm**2 / 12.0
            else:
                zs = np.array([self._resting(nearest_chain(r, z))[0] for r in rays[1:] if r])
                slope_var = float(np.mean(np.square(zs - z))) if len(zs) else ch.length_mm**2 / 12.0
                var = slope_var + self._sigma_end**2
            self._z = z
            out = (z, math.sqrt(var))
        self._last = (key, out)
        return out


class BranchIndex:
    """Which branch (edge) of a centerline graph a point lies on.

    Parameters
    ----------
    centerline : CenterlineGraph
    """

    def __init__(self, centerline: CenterlineGraph) -> None:
        pts, ids = [], []
        self.edges: list[tuple[int, int, int]] = []
        for i, (a, b, k, d) in enumerate(centerline.graph.edges(keys=True, data=True)):
            p = np.asarray(d["points_mm"], float)
            pts.append(p)
            ids.append(np.full(len(p), i))
            self.edges.append((int(a), int(b), int(k)))
        # A blob's medial axis is a point: no branches, nothing to assign.
        self._ids = np.concatenate(ids) if ids else np.zeros(0, int)
        self._tree = cKDTree(np.vstack(pts)) if pts else None
        g = centerline.graph
        self._nodes = {
            int(n): (np.asarray(d["position_mm"], float), float(d.get("radius_mm", 0.0)), str(d.get("kind", "")))
            for n, d in g.nodes(data=True)
        }
        junctions = [n for n in g.nodes if g.degree(n) >= 3]
        self._jn = [int(n) for n in junctions]
        self._jc = np.array([g.nodes[n]["position_mm"] for n in junctions], float).reshape(-1, 3)
        self._jr = np.array([g.nodes[n]["radius_mm"] for n in junctions], float)

    def branch_of(self, p_mm: FloatArray) -> int | None:
        """Index of the branch nearest ``p_mm`` (3,) mm; None inside a junction's inscribed sphere or with no branches."""
        p = np.asarray(p_mm, float)
        if self._tree is None or not np.all(np.isfinite(p)):
            return None
        if len(self._jr) and bool(np.any(np.linalg.norm(self._jc - p[None], axis=1) < self._jr)):
            return None
        _, i = self._tree.query(p)
        return int(self._ids[i])

    def junction_of(self, p_mm: FloatArray) -> int | None:
        """The junction node whose inscribed sphere holds ``p_mm`` (the nearest such), or None."""
        p = np.asarray(p_mm, float)
        if not len(self._jr) or not np.all(np.isfinite(p)):
            return None
        d = np.linalg.norm(self._jc - p[None], axis=1)
        inside = np.flatnonzero(d < self._jr)
        return None if not len(inside) else self._jn[int(inside[np.argmin(d[inside])])]

    def agrees(self, estimate_mm: FloatArray, truth_branch: int) -> bool:
        """Whether an estimate is on the truth's branch, or inside a junction at one of its ends."""
        b = self.branch_of(estimate_mm)
        if b is not None:
            return b == truth_branch
        j = self.junction_of(estimate_mm)
        return j is not None and j in self.edges[truth_branch][:2]

    def label(self, index: int, named: dict[str, FloatArray] | None = None) -> str:
        """A branch in words: its two ends, named where a named point (start, goal) lies at one.

        ``named`` : name -> (3,) mm; a name is used for a node within four of its radii (goals
        sit a little inside their branch's end).
        """
        a, b, _ = self.edges[index]

        def name(n: int) -> str:
            p, r, kind = self._nodes[n]
            for k, q in (named or {}).items():
                if float(np.linalg.norm(np.asarray(q, float) - p)) <= max(4.0 * r, 1.0):
                    return k
            return f"{'junction' if kind == 'junction' else 'end'} {n}"

        return f"{name(a)} - {name(b)}"
