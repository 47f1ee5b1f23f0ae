"""Generated tortuous tubes with exact truth: smooth 3-D curves with radius profiles (stenoses, aneurysms).

The centreline is a smooth curve: a straight run along +x with sinusoidal bends in y and z
whose amplitudes are scaled down until the curvature radius stays above ``min_bend_ratio``
times the largest lumen radius everywhere. The radius profile is ``radius_mm`` with an
optional stenosis (a Gaussian narrowing by ``stenosis`` of the radius) and an optional
aneurysm (a Gaussian widening by ``aneurysm``). The lumen is the union of short cones
between samples of the curve with spheres at the joints, so the wall is smooth where the
curve bends; a draw whose curve comes back near itself is refused.

The truth: the centerline pieces (one cone per sample step), the route from START (4 mm in)
to END (4 mm before the far end) and its length along the curve, the narrowest radius and
the largest robot that passes (2 r_min cos(pi / SEGMENTS)).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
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
from autonav.worldgen.tree import GOAL_INSET_MM


@dataclass(frozen=True)
class TubeParams:
    """A tube family member (mm).

    Attributes
    ----------
    length_mm : float
        Length of the run along x (the curve is longer).
    radius_mm : float
        Lumen radius away from a stenosis or an aneurysm.
    bends : int
        Sinusoidal bends over the length (0: straight).
    tortuosity : float
        Bend amplitude as a share of the length between bends, before the curvature limit.
    three_d : bool
        Bend in z as well as in y.
    stenosis, aneurysm : float
        Narrowing (share of the radius, [0, 0.8]) and widening (share, [0, 2]) at random places.
    step_mm : float
        Length of one piece of the centerline.
    min_bend_ratio : float
        Curvature radius / largest lumen radius, at least (>= 1.5).
    robot_diameter_mm : float
    """

    length_mm: float = 120.0
    radius_mm: float = 2.0
    bends: int = 3
    tortuosity: float = 0.25
    three_d: bool = True
    stenosis: float = 0.0
    aneurysm: float = 0.0
    step_mm: float = 2.0
    min_bend_ratio: float = 3.0
    robot_diameter_mm: float = 1.0

    def __post_init__(self) -> None:
        for name in ("length_mm", "radius_mm", "step_mm", "robot_diameter_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise SettingsError(f"{name} must be a positive number of mm, got {v!r}")
        if not (isinstance(self.bends, int) and 0 <= self.bends <= 12):
            raise SettingsError(f"bends must be an integer in [0, 12], got {self.bends!r}")
        if not (0 <= self.tortuosity <= 1):
            raise SettingsError(f"tortuosity must be in [0, 1], got {self.tortuosity}")
        if not (0 <= self.stenosis <= 0.8) or not (0 <= self.aneurysm <= 2.0):
            raise SettingsError("stenosis must be in [0, 0.8] and aneurysm in [0, 2]")
        if self.min_bend_ratio < 1.5:
            raise SettingsError(f"min_bend_ratio must be >= 1.5, got {self.min_bend_ratio}")
        if self.length_mm / self.step_mm > 400:
            raise SettingsError(f"{self.length_mm / self.step_mm:.0f} pieces: at most 400 (a longer step_mm)")


@dataclass(frozen=True)
class TubeTruth:
    """What is exactly true of a generated tube (mm)."""

    route_length_mm: float
    min_radius_mm: float
    max_robot_diameter_mm: float
    min_bend_radius_mm: float
    ends: int = 2
    junctions: int = 0


@dataclass(frozen=True)
class GeneratedTube(GeneratedWorld):
    """A generated tube: its world (to write or load) and its exact truth."""

    params: TubeParams
    seed: int
    spec: WorldSpec
    truth: TubeTruth

    def label(self) -> str:
        return f"autonav.worldgen.tube (seed {self.seed})"

    def truth_json(self) -> dict[str, Any]:
        return {"params": asdict(self.params), "seed": self.seed, **asdict(self.truth)}


def _curve(p: TubeParams, rng: np.random.Generator, scale: float, n: int) -> np.ndarray:
    x = np.linspace(0.0, p.length_mm, n)
    pts = np.zeros((n, 3))
    pts[:, 0] = x
    if p.bends:
        wl = p.length_mm / p.bends
        for axis in (1, 2) if p.three_d else (1,):
            phase = rng.uniform(0, 2 * math.pi)
            amp = scale * p.tortuosity * wl * rng.uniform(0.5, 1.0)
            # Zero at both ends, so START and END lie on the axis.
            pts[:, axis] = amp * np.sin(math.pi * p.bends * x / p.length_mm + phase) * np.sin(math.pi * x / p.length_mm)
    return pts


def _bend_radius(pts: np.ndarray) -> float:
    """Smallest curvature radius of a sampled curve (circumcircle of consecutive triples), mm."""
    a, b, c = pts[:-2], pts[1:-1], pts[2:]
    ab, bc, ca = np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1)
    area2 = np.linalg.norm(np.cross(b - a, c - a), axis=1)
    with np.errstate(divide="ignore"):
        r = np.where(area2 > 1e-12, ab * bc * ca / (2 * np.maximum(area2, 1e-300)), np.inf)
    return float(r.min()) if len(r) else math.inf


def generate_tube(params: TubeParams | None = None, seed: int = 0) -> GeneratedTube:
    """A tube of the family ``params`` drawn with ``seed`` (same inputs: byte-identical files)."""
    p = params or TubeParams()
    rng = np.random.default_rng([check_seed(seed), 0x70BE])
    n = int(round(p.length_mm / p.step_mm)) + 1
    s_frac = np.linspace(0.0, 1.0, n)
    radius = np.full(n, p.radius_mm)
    for share, sign in ((p.stenosis, -1.0), (p.aneurysm, 1.0)):
        if share > 0:
            at, width = rng.uniform(0.3, 0.7), rng.uniform(0.04, 0.1)
            radius *= 1.0 + sign * share * np.exp(-(((s_frac - at) / width) ** 2))
    radius = np.round(radius, 6)
    # The bends' amplitudes: as drawn, then halved until the curvature limit holds.
    state = rng.bit_generator.state
    scale = 1.0
    for _ in range(40):
        rng.bit_generator.state = state  # the same draw, smaller
        pts = np.round(_curve(p, rng, scale, n), 6)
        if _bend_radius(pts) >= p.min_bend_ratio * float(radius.max()):
            break
        scale *= 0.8
    bend = _bend_radius(pts)
    # The curve may not come back near itself: pieces more than a few radii apart along it stay a wall apart.
    reach = int(math.ceil(4 * float(radius.max()) / p.step_mm)) + 1
    for i in range(n):
        far = np.arange(i + reach, n)
        if len(far):
            d = np.linalg.norm(pts[far] - pts[i], axis=1) - radius[far] - radius[i]
            if float(d.min()) < 0.5:
                raise SettingsError("this draw's tube comes back near itself: choose another seed or less tortuosity")
    parts = [cone(pts[i], pts[i + 1], radius[i], radius[i + 1]) for i in range(n - 1)]
    parts += [mf.Manifold.sphere(float(radius[i]), SEGMENTS).translate(tuple(pts[i])) for i in range(1, n - 1)]
    lumen = union(parts)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    start = np.array([arc[0] + GOAL_INSET_MM, arc[-1] - GOAL_INSET_MM])
    ends = [np.array([np.interp(s, arc, pts[:, k]) for k in range(3)]) for s in start]
    r_way = np.interp(np.linspace(start[0], start[1], 4 * n), arc, radius)
    r_min = float(min(r_way.min(), radius[(arc >= start[0]) & (arc <= start[1])].min()))
    truth = TubeTruth(
        route_length_mm=round(float(start[1] - start[0]), 6),
        min_radius_mm=round(r_min, 6),
        max_robot_diameter_mm=round(2 * r_min * math.cos(math.pi / SEGMENTS), 6),
        min_bend_radius_mm=round(bend, 6),
    )
    kind = "3-D" if p.three_d else "flat"
    spec = WorldSpec(
        id=f"tube-b{p.bends}-t{p.tortuosity:g}-{'3d' if p.three_d else 'flat'}-st{p.stenosis:g}-an{p.aneurysm:g}-s{seed}",
        title=f"Tortuous {kind} tube, {p.bends} bends (seed {seed})",
        description=(
            f"radius {p.radius_mm:g} mm (stenosis {p.stenosis:g}, aneurysm {p.aneurysm:g}); "
            f"route {truth.route_length_mm:.1f} mm; narrowest radius {truth.min_radius_mm:.2f} mm."
        ),
        robot=helix_robot(p.robot_diameter_mm),
        start=("START", tuple(float(x) for x in np.round(ends[0], 6))),  # type: ignore[arg-type]
        goals=[("END", tuple(float(x) for x in np.round(ends[1], 6)))],  # type: ignore[list-item]
        fiducials=corner_fiducials(lumen.bounds),
        imaging=imaging_around(lumen.bounds),
        pieces=[
            Piece(tuple(pts[i]), tuple(pts[i + 1]), float(radius[i]), float(radius[i + 1]))  # type: ignore[arg-type]
            for i in range(n - 1)
        ],
        lumen=lumen,
        block_margin_mm=10.0,
        write_lumen=True,
    )
    return GeneratedTube(p, seed, spec, truth)
