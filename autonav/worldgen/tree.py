"""Generated branching lumens with exact truth: the seed's trunk-and-cones family and Murray trees.

- :class:`ConesParams`: a cylindrical trunk splitting into ``n`` cones that narrow to their
  tip diameters, spread over a fan of angles (the seed's branch phantom is 3 cones at
  -30, 0, 30 degrees narrowing to 1, 2, 3 mm); the junction sharp (the plain union) or
  rounded by a sphere of the trunk's radius.
- :class:`MurrayParams`: a binary tree of cylinders of depth 1-4 whose radii obey Murray's
  law, r0^3 = r1^3 + r2^3, with an uneven split (r2 / r1 = ``asymmetry``), segment lengths
  proportional to radius, flat (z = 0) or 3-D (each split turned about its parent's axis).

The truth is exact, from the pieces: the centerline (one straight cone per branch, with the
radius at both ends), the topology (ends: the root and every tip; junctions), for every goal
(4 mm inside each tip, as in branch-v1) the route from the start and its length, and the
largest robot diameter that reaches it: twice the smallest radius on the way, times
cos(pi / SEGMENTS) for the faceted mesh's inscribed circle. Deterministic from the seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import manifold3d as mf
import numpy as np

from autonav.errors import SettingsError
from autonav.worldgen.build import (
    SEGMENTS,
    GeneratedWorld,
    Piece,
    WorldSpec,
    check_seed,
    cone,
    corner_fiducials,
    helix_robot,
    imaging_around,
    union,
)

GOAL_INSET_MM = 4.0  # START and the goals lie this far inside the open ends (at most half the branch)


def inset_mm(branch_length_mm: float) -> float:
    """How far inside an open end START or a goal lies: GOAL_INSET_MM, or half a shorter branch."""
    return min(GOAL_INSET_MM, 0.5 * branch_length_mm)


JUNCTIONS = ("sharp", "sphere", "fillet")


def _positive(obj: object, *names: str) -> None:
    for name in names:
        v = getattr(obj, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise SettingsError(f"{name} must be a positive number, got {v!r}")


@dataclass(frozen=True)
class ConesParams:
    """Trunk and cones (mm, degrees).

    Attributes
    ----------
    n_cones : int
        Branches at the junction (1-6).
    fan_deg : float
        Angle between the outermost cones (0 for one cone); at least 20 degrees between neighbours.
    trunk_length_mm, trunk_diameter_mm : float
    cone_length_mm : float
    tip_diameters_mm : tuple of float or None
        One per cone (>= 0.5 mm, at most the trunk's); drawn in [0.5, trunk] when None.
    junction : {"sharp", "sphere", "fillet"}
        The plain union, a sphere of the trunk's radius at the junction, or a fillet: the convex
        hull of the trunk's and the cones' first trunk radius past the junction, which fills the
        crotches between them.
    robot_diameter_mm : float
        Diameter of the helix the world carries.
    """

    n_cones: int = 3
    fan_deg: float = 60.0
    trunk_length_mm: float = 60.0
    trunk_diameter_mm: float = 6.0
    cone_length_mm: float = 60.0
    tip_diameters_mm: tuple[float, ...] | None = None
    junction: str = "sphere"
    robot_diameter_mm: float = 1.5

    def __post_init__(self) -> None:
        if not (isinstance(self.n_cones, int) and 1 <= self.n_cones <= 6):
            raise SettingsError(f"n_cones must be an integer in [1, 6], got {self.n_cones!r}")
        _positive(self, "trunk_length_mm", "trunk_diameter_mm", "cone_length_mm", "robot_diameter_mm")
        if not (0 <= self.fan_deg <= 180):
            raise SettingsError(f"fan_deg must be in [0, 180], got {self.fan_deg}")
        if self.n_cones > 1 and self.fan_deg / (self.n_cones - 1) < 20.0 - 1e-9:
            raise SettingsError(f"cones {self.fan_deg / (self.n_cones - 1):g} degrees apart: at least 20 needed")
        if self.junction not in JUNCTIONS:
            raise SettingsError(f"unknown junction {self.junction!r} ({', '.join(JUNCTIONS)})")
        if self.tip_diameters_mm is not None:
            if len(self.tip_diameters_mm) != self.n_cones:
                raise SettingsError(f"{len(self.tip_diameters_mm)} tip diameters for {self.n_cones} cones")
            if any(not (0.5 <= d <= self.trunk_diameter_mm) for d in self.tip_diameters_mm):
                raise SettingsError(f"tip diameters must be in [0.5, {self.trunk_diameter_mm:g}] mm")


@dataclass(frozen=True)
class MurrayParams:
    """A binary Murray tree (mm, degrees).

    Attributes
    ----------
    depth : int
        Generations of splits (1-4).
    root_diameter_mm : float
    length_per_radius : float
        Segment length / its radius.
    asymmetry : float
        r2 / r1 at every split, in (0, 1] (1: symmetric).
    split_deg : float
        Angle between the two children.
    three_d : bool
        Turn each split about its parent's axis by a random angle (else the tree is flat).
    robot_diameter_mm : float
    """

    depth: int = 3
    root_diameter_mm: float = 6.0
    length_per_radius: float = 12.0
    asymmetry: float = 0.7
    split_deg: float = 70.0
    three_d: bool = False
    robot_diameter_mm: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.depth, int) and 1 <= self.depth <= 4):
            raise SettingsError(f"depth must be an integer in [1, 4], got {self.depth!r}")
        _positive(self, "root_diameter_mm", "length_per_radius", "robot_diameter_mm")
        if not (0 < self.asymmetry <= 1):
            raise SettingsError(f"asymmetry must be in (0, 1], got {self.asymmetry}")
        if not (20 <= self.split_deg <= 160):
            raise SettingsError(f"split_deg must be in [20, 160], got {self.split_deg}")


@dataclass(frozen=True)
class TreeTruth:
    """What is exactly true of a generated tree (mm).

    Attributes
    ----------
    ends, junctions : int
        Open ends (the root and every tip) and branching points.
    goals : dict
        Per goal name: ``route_length_mm`` from the start, ``min_radius_mm`` on the way and
        ``max_robot_diameter_mm`` that reaches it.
    """

    ends: int
    junctions: int
    goals: dict[str, dict[str, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class GeneratedTree(GeneratedWorld):
    """A generated tree: its world (to write or load) and its exact truth."""

    family: str
    params: ConesParams | MurrayParams
    seed: int
    spec: WorldSpec
    truth: TreeTruth

    def label(self) -> str:
        return f"autonav.worldgen.tree ({self.family}, seed {self.seed})"

    def truth_json(self) -> dict[str, Any]:
        return {"family": self.family, "params": asdict(self.params), "seed": self.seed, **asdict(self.truth)}


@dataclass
class _Branch:
    start: np.ndarray
    end: np.ndarray
    r0: float
    r1: float
    parent: int | None


def _r(v: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(x) for x in np.round(v, 6))  # type: ignore[return-value]


def _world(
    family: str, wid: str, title: str, branches: list[_Branch], robot_d: float, parts: list[mf.Manifold], seed: int
) -> tuple[WorldSpec, TreeTruth]:
    lumen = union(parts)
    children = {i: [j for j, b in enumerate(branches) if b.parent == i] for i in range(len(branches))}
    tips = [i for i, c in children.items() if not c]
    goals, truth_goals = [], {}
    inscribed = math.cos(math.pi / SEGMENTS)
    start_inset = inset_mm(float(np.linalg.norm(branches[0].end - branches[0].start)))
    for n, i in enumerate(tips):
        b = branches[i]
        axis = (b.end - b.start) / np.linalg.norm(b.end - b.start)
        g = b.end - inset_mm(float(np.linalg.norm(b.end - b.start))) * axis
        name = f"END_{n + 1}"
        goals.append((name, _r(g)))
        # The way there: the tip branch up to the goal, then its ancestors.
        length = float(np.linalg.norm(g - b.start))
        frac = length / float(np.linalg.norm(b.end - b.start))
        r_min = min(b.r0, b.r0 + frac * (b.r1 - b.r0))
        k = b.parent
        while k is not None:
            length += float(np.linalg.norm(branches[k].end - branches[k].start))
            r_min = min(r_min, branches[k].r0, branches[k].r1)
            k = branches[k].parent
        length -= start_inset  # from START, inside the root's open end
        truth_goals[name] = {
            "route_length_mm": round(length, 6),
            "min_radius_mm": round(r_min, 6),
            "max_robot_diameter_mm": round(2 * r_min * inscribed, 6),
        }
    root = branches[0]
    u0 = (root.end - root.start) / np.linalg.norm(root.end - root.start)
    start = root.start + start_inset * u0
    spec = WorldSpec(
        id=wid,
        title=title,
        description=f"{len(tips)} tips; generated by autonav.worldgen.tree ({family}, seed {seed}).",
        robot=helix_robot(robot_d),
        start=("START", _r(start)),
        goals=goals,
        fiducials=corner_fiducials(lumen.bounds),
        imaging=imaging_around(lumen.bounds),
        pieces=[Piece(_r(b.start), _r(b.end), round(b.r0, 6), round(b.r1, 6)) for b in branches],
        lumen=lumen,
        block_margin_mm=10.0,
        write_lumen=True,
    )
    junctions = sum(1 for c in children.values() if len(c) >= 2)  # one child continues a branch: no junction
    return spec, TreeTruth(ends=len(tips) + 1, junctions=junctions, goals=truth_goals)


def generate_cones(params: ConesParams | None = None, seed: int = 0) -> GeneratedTree:
    """A trunk-and-cones tree (the seed's branch phantom family)."""
    p = params or ConesParams()
    rng = np.random.default_rng([check_seed(seed), 0xC0DE])
    R = 0.5 * p.trunk_diameter_mm
    j = np.array([p.trunk_length_mm, 0.0, 0.0])
    tips = p.tip_diameters_mm or tuple(round(float(rng.uniform(0.5, p.trunk_diameter_mm)), 3) for _ in range(p.n_cones))
    branches = [_Branch(np.zeros(3), j, R, R, None)]
    parts = [cone((0, 0, 0), j, R, R)]
    if p.junction == "sphere":
        parts.append(mf.Manifold.sphere(R, SEGMENTS).translate(tuple(j)))
    angles = [0.0] if p.n_cones == 1 else list(np.linspace(-0.5 * p.fan_deg, 0.5 * p.fan_deg, p.n_cones))
    for ang, tip in zip(angles, tips, strict=True):
        e = np.round(
            j + p.cone_length_mm * np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0.0]), 6
        )
        branches.append(_Branch(j, e, R, 0.5 * tip, 0))
        parts.append(cone(j, e, R, 0.5 * tip))
    if p.junction == "fillet":
        # Short stubs around the junction (a trunk radius along each branch, at that point's
        # radius); their hull only adds lumen between the branches, so the truth is unchanged.
        u = [(b.end - b.start) / np.linalg.norm(b.end - b.start) for b in branches]
        stubs = [cone(j - R * u[0], j, R, R)]
        for b, d in zip(branches[1:], u[1:], strict=True):
            reach = min(R, 0.5 * float(np.linalg.norm(b.end - b.start)))
            r_at = b.r0 + (b.r1 - b.r0) * reach / float(np.linalg.norm(b.end - b.start))
            stubs.append(cone(j, j + reach * d, R, r_at))
        parts.append(mf.Manifold.batch_hull(stubs))
    wid = f"cones-{p.n_cones}-f{p.fan_deg:g}-{p.junction}-s{seed}"
    spec, truth = _world(
        "cones", wid, f"Trunk and {p.n_cones} cones ({p.junction} junction)", branches, p.robot_diameter_mm, parts, seed
    )
    return GeneratedTree("cones", p, seed, spec, truth)


def _turn(v: np.ndarray, axis: np.ndarray, ang: float) -> np.ndarray:
    """``v`` rotated by ``ang`` rad about the unit ``axis`` (Rodrigues)."""
    return v * math.cos(ang) + np.cross(axis, v) * math.sin(ang) + axis * float(axis @ v) * (1 - math.cos(ang))


def generate_murray(params: MurrayParams | None = None, seed: int = 0) -> GeneratedTree:
    """A binary Murray tree: r0^3 = r1^3 + r2^3 at every split, r2 = asymmetry r1."""
    p = params or MurrayParams()
    rng = np.random.default_rng([check_seed(seed), 0x3A77])
    k = p.asymmetry
    f1 = (1.0 / (1.0 + k**3)) ** (1.0 / 3.0)  # r1 / r0
    r0 = 0.5 * p.root_diameter_mm
    branches = [_Branch(np.zeros(3), np.array([p.length_per_radius * r0, 0.0, 0.0]), r0, r0, None)]
    parts: list[mf.Manifold] = []
    normal0 = np.array([0.0, 0.0, 1.0])  # the plane of a flat tree's splits
    frontier = [(0, normal0)]
    for _ in range(p.depth):
        nxt = []
        for i, nrm in frontier:
            b = branches[i]
            u = (b.end - b.start) / np.linalg.norm(b.end - b.start)
            plane_n = _turn(nrm, u, float(rng.uniform(0, math.pi))) if p.three_d else nrm
            half = math.radians(0.5 * p.split_deg)
            # The thinner child turns more (flow-splitting rule of thumb): angles in proportion to the other's radius.
            radii = (b.r1 * f1, b.r1 * f1 * k)
            a1 = 2 * half * radii[1] ** 2 / (radii[0] ** 2 + radii[1] ** 2)
            for r, ang in ((radii[0], a1), (radii[1], -(2 * half - a1))):
                d = _turn(u, plane_n, ang)
                e = np.round(b.end + p.length_per_radius * r * d, 6)
                branches.append(_Branch(b.end.copy(), e, r, r, i))
                nxt.append((len(branches) - 1, plane_n))
        frontier = nxt
    for i, b in enumerate(branches):
        parts.append(cone(b.start, b.end, b.r0, b.r1))
        if any(c.parent == i for c in branches):  # a round joint of the parent's radius where it splits
            parts.append(mf.Manifold.sphere(b.r1, SEGMENTS).translate(tuple(b.end)))
    _check_clear(branches)
    wid = f"murray-d{p.depth}-a{p.asymmetry:g}-{'3d' if p.three_d else 'flat'}-s{seed}"
    title = f"Murray tree, depth {p.depth}, asymmetry {p.asymmetry:g} ({'3-D' if p.three_d else 'flat'})"
    spec, truth = _world("murray", wid, title, branches, p.robot_diameter_mm, parts, seed)
    return GeneratedTree("murray", p, seed, spec, truth)


def _segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray, n: int = 33) -> float:
    """Smallest distance between two segments (sampled on the first, exact to the second), mm."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = a0 + t * (a1 - a0)
    d = b1 - b0
    s = np.clip(((pts - b0) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(pts - (b0 + s[:, None] * d), axis=1)))


def _check_clear(branches: list[_Branch], wall_mm: float = 0.5) -> None:
    """Refuse a draw whose branches (other than those meeting at a joint) come closer than a wall apart.

    Two branches that touched would merge into a channel the truth does not have.
    """
    for i, a in enumerate(branches):
        for j in range(i + 1, len(branches)):
            b = branches[j]
            if a.parent == j or b.parent == i or (a.parent is not None and a.parent == b.parent):
                continue  # they meet at a joint
            gap = _segment_distance(a.start, a.end, b.start, b.end) - max(a.r0, a.r1) - max(b.r0, b.r1)
            if gap < wall_mm:
                raise SettingsError(
                    f"this draw's branches {i} and {j} come {gap:.2f} mm apart (< {wall_mm} mm wall): "
                    "choose another seed, a wider split angle or a longer length_per_radius"
                )


def murray_residual(truth_pieces: list[Piece]) -> float:
    """Largest relative violation of r_parent^3 = sum r_child^3 over a tree's splits (0 for an exact Murray tree)."""
    worst = 0.0
    for a in truth_pieces:
        kids = [b for b in truth_pieces if np.allclose(b.start, a.end)]
        if kids:
            worst = max(worst, abs(a.r1**3 - sum(b.r0**3 for b in kids)) / a.r1**3)
    return worst
