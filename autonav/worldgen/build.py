"""Building blocks of generated worlds: closed channel meshes (manifold3d booleans) and the world folder.

Meshes are built with manifold3d, whose booleans give closed, manifold unions of channel
pieces; vertices are rounded so files do not depend on the last float bits. A world folder
holds ``world.toml`` (with the true centerline as ``[[truth.centerline]]`` pieces) and its
meshes: the lumen (fluid volume) and/or the phantom block with the channels as a cavity.
Used by ``worlds/generate.py`` (the built-in phantoms, byte-for-byte) and the generators in
this package. Units: mm, twin frame; phantoms lie in the z = 0 plane, X-rays travel along -z.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import manifold3d as mf
import numpy as np
import trimesh

from autonav.errors import SettingsError
from autonav.world import World, load_world

MAGNET = {"moment_A_m2": 113.0, "diameter_mm": 50.0, "length_mm": 50.0, "max_frequency_hz": 100.0}
SEGMENTS = 64  # facets around a round channel: MIS radius = r cos(pi/64) = 0.9988 r


def check_seed(seed: object) -> int:
    """A generator's seed: a non-negative integer (named error otherwise)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SettingsError(f"seed must be a non-negative integer, got {seed!r}")
    return seed


@dataclass
class Piece:
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    r0: float
    r1: float


@dataclass
class WorldSpec:
    id: str
    title: str
    description: str
    robot: dict[str, object]
    start: tuple[str, tuple[float, float, float]]
    goals: list[tuple[str, tuple[float, float, float]]]
    fiducials: list[tuple[str, tuple[float, float, float], float]]
    imaging: dict[str, object]
    pieces: list[Piece]
    lumen: trimesh.Trimesh | None = None
    block_margin_mm: float = 10.0
    extra: dict[str, dict[str, object]] = field(default_factory=dict)
    write_lumen: bool = True
    magnet: dict[str, float] = field(default_factory=lambda: dict(MAGNET))


def _frame(direction: np.ndarray) -> np.ndarray:
    """Rotation taking +z to ``direction``."""
    z = direction / np.linalg.norm(direction)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def cone(a, b, r0: float, r1: float) -> mf.Manifold:
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    m = mf.Manifold.cylinder(length, r0, r1, SEGMENTS)
    t = np.column_stack([_frame(d), a])
    return m.transform(t)


def box(a, b, half_width: float, half_height: float) -> mf.Manifold:
    """Square-section corridor from a to b (in the xy plane), extended by half a width at both ends."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    u = d / length
    size = (length + 2 * half_width, 2 * half_width, 2 * half_height)
    m = mf.Manifold.cube(size, center=True)
    rot = np.column_stack([u, np.cross([0, 0, 1.0], u), [0, 0, 1.0]])
    c = 0.5 * (a + b)
    return m.transform(np.column_stack([rot, c]))


def shaft(a, b, half_width: float, half_height: float) -> mf.Manifold:
    """Vertical square shaft between two cell centres a and b (same x, y), reaching half a corridor height past each."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo, hi = min(a[2], b[2]) - half_height, max(a[2], b[2]) + half_height
    m = mf.Manifold.cube((2 * half_width, 2 * half_width, hi - lo), center=True)
    return m.translate((float(a[0]), float(a[1]), 0.5 * (lo + hi)))


def to_trimesh(m: mf.Manifold) -> trimesh.Trimesh:
    mesh = m.to_mesh64()
    v = np.asarray(mesh.vert_properties)[:, :3].astype(np.float64)
    f = np.asarray(mesh.tri_verts).astype(np.int64)
    # Round so the text/STL output does not depend on the last float bits.
    return trimesh.Trimesh(np.round(v, 6), f, process=False)


def union(parts: list[mf.Manifold]) -> trimesh.Trimesh:
    return to_trimesh(mf.Manifold.batch_boolean(parts, mf.OpType.Add))


# --------------------------------------------------------------------------- worlds

FLUID_WATER = {"viscosity_Pa_s": 1.0e-3, "density_kg_m3": 1000.0}


def arm_for(center: tuple[float, float]) -> dict[str, object]:
    cx, cy = center
    return {
        "base_mm": [cx, cy - 450.0, -100.0],
        "reach_mm": 800.0,
        "max_speed_mm_s": 80.0,
        "max_axis_rate_rad_s": 1.5,
        "min_magnet_distance_mm": 60.0,
        "lag_s": 0.03,
        "home_mm": [cx, cy, -150.0],  # below the phantom: the pull presses the robot on the floor
    }


def imaging_for(bounds: np.ndarray, pixel_mm: float, size=(640, 480), pps=15.0) -> dict[str, object]:
    c = 0.5 * (bounds[0] + bounds[1])
    # Image x right = twin +x; image y down = twin -y.
    ox = size[0] / 2 - c[0] / pixel_mm
    oy = size[1] / 2 + c[1] / pixel_mm
    return {
        "pixel_size_mm": pixel_mm,
        "image_size_px": list(size),
        "phantom_origin_px": [round(ox, 3), round(oy, 3)],
        "rotation_deg": 0.0,
        "pulse_rate_pps": pps,
    }


# --------------------------------------------------------------------------- writing


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(round(float(v), 6))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


def _table(name: str, d: Mapping[str, object]) -> str:
    return f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in d.items()) + "\n"


def write_world(spec: WorldSpec, out: Path, meshes: dict[str, str], generator: str = "worlds/generate.py") -> None:
    """Write ``out/world.toml`` for ``spec`` with these mesh files (the meshes are written by the caller)."""
    lines = [
        f"# Generated by {generator}: edit the generator, not this file.\n",
        "schema = 1\n",
        f"id = {_toml_value(spec.id)}\n",
        f"title = {_toml_value(spec.title)}\n",
        f"description = {_toml_value(spec.description)}\n",
        'units = "mm"\n\n',
        _table("meshes", meshes),
        _table("robot", spec.robot),
        _table("start", {"name": spec.start[0], "position_mm": list(spec.start[1])}),
    ]
    for name, pos in spec.goals:
        lines.append(_table("[goals]", {"name": name, "position_mm": list(pos)}).replace("[[[goals]]]", "[[goals]]"))
    for name, pos, dia in spec.fiducials:
        lines.append(
            _table("[fiducials]", {"name": name, "position_mm": list(pos), "diameter_mm": dia}).replace(
                "[[[fiducials]]]", "[[fiducials]]"
            )
        )
    imaging = {k: v for k, v in spec.imaging.items() if k != "carm"}
    lines.append(_table("imaging", imaging))
    carm = spec.imaging.get("carm")
    if carm is not None:  # a cone-beam C-arm (the parallel camera when absent)
        lines.append(_table("imaging.carm", carm))  # type: ignore[arg-type]
    lines.append(_table("magnet", spec.magnet))
    if spec.lumen is None:
        raise ValueError(f"world {spec.id}: no lumen mesh to place the arm by")
    c = 0.5 * (np.asarray(spec.lumen.bounds[0]) + np.asarray(spec.lumen.bounds[1]))
    lines.append(_table("arm", arm_for((round(float(c[0]), 3), round(float(c[1]), 3)))))
    lines.append(_table("fluid", FLUID_WATER))
    for k, v in spec.extra.items():
        lines.append(_table(k, v))
    for pc in spec.pieces:
        lines.append(
            _table(
                "[truth.centerline]",
                {
                    "start_mm": [float(x) for x in pc.start],
                    "end_mm": [float(x) for x in pc.end],
                    "radius_start_mm": pc.r0,
                    "radius_end_mm": pc.r1,
                },
            ).replace("[[[truth.centerline]]]", "[[truth.centerline]]")
        )
    (out / "world.toml").write_text("".join(lines).rstrip() + "\n", encoding="utf-8")


def twin_block(lumen: trimesh.Trimesh, margin: float, fid: list) -> trimesh.Trimesh:
    """Phantom block (outward) with the lumen as a cavity (inward-facing shell)."""
    pts = np.vstack([lumen.bounds, np.array([f[1] for f in fid])])
    lo = pts.min(0) - margin
    hi = pts.max(0) + margin
    lo[2], hi[2] = lumen.bounds[0][2] - margin, lumen.bounds[1][2] + margin
    block = trimesh.creation.box(bounds=np.round(np.array([lo, hi]), 3))
    cav = lumen.copy()
    cav.invert()
    return trimesh.util.concatenate([block, cav])


def write_folder(spec: WorldSpec, out: Path, generator: str = "worlds/generate.py") -> Path:
    """Write the world folder of ``spec``: ``twin.obj`` (block with cavity), ``lumen.stl`` when asked, ``world.toml``."""
    if spec.lumen is None:
        raise ValueError(f"world {spec.id}: no lumen mesh to write")
    out.mkdir(parents=True, exist_ok=True)
    meshes = {"twin": "twin.obj"}
    twin = twin_block(spec.lumen, spec.block_margin_mm, spec.fiducials)
    (out / "twin.obj").write_text(str(twin.export(file_type="obj", include_normals=False)), encoding="utf-8")
    if spec.write_lumen:
        spec.lumen.export(out / "lumen.stl")
        meshes["lumen"] = "lumen.stl"
    write_world(spec, out, meshes, generator)
    return out / "world.toml"


def helix_robot(diameter_mm: float) -> dict[str, object]:
    """The seed's soft helix (branch-v1: 1.5 mm), scaled to ``diameter_mm``: the ``[robot]`` table."""
    d = float(diameter_mm)
    return {
        "kind": "helix",
        "diameter_mm": d,
        "length_mm": round(d * 10.0 / 3.0, 6),
        "pitch_mm": d,
        "magnetic_moment_A_m2": 0.0005,
        "density_kg_m3": 3190.0,
        "handedness": 1,
        "mm_per_rev": round(0.47 * d / 1.5, 6),
    }


def corner_fiducials(bounds: np.ndarray, gap_mm: float = 6.0, diameter_mm: float = 2.0) -> list:
    """Three fiducials in z = 0 outside the lumen's x-y box (corners lo-lo, hi-lo, lo-hi), ``gap_mm`` from it."""
    lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
    corners = ((lo[0], lo[1]), (hi[0], lo[1]), (lo[0], hi[1]))
    signs = ((-1, -1), (1, -1), (-1, 1))
    return [
        (f"F{i + 1}", (round(float(x + sx * gap_mm), 3), round(float(y + sy * gap_mm), 3), 0.0), diameter_mm)
        for i, ((x, y), (sx, sy)) in enumerate(zip(corners, signs, strict=True))
    ]


def imaging_around(bounds: np.ndarray, margin_mm: float = 20.0) -> dict[str, object]:
    """A 640 x 480 view centred on the lumen, its pixel size fitting the x-y extent plus ``margin_mm`` (>= 0.1 mm)."""
    ext = np.asarray(bounds[1], float) - np.asarray(bounds[0], float)
    return imaging_for(bounds, round(max(0.1, (ext[0] + margin_mm) / 600.0, (ext[1] + margin_mm) / 440.0), 4))


class GeneratedWorld:
    """What every generator returns (a frozen dataclass with ``spec`` and ``seed``): a world to write or load.

    Subclasses give the generator's label and the truth as JSON.
    """

    spec: WorldSpec
    seed: int

    @property
    def id(self) -> str:
        return self.spec.id

    def label(self) -> str:
        """Who made it, for the world file's header."""
        raise NotImplementedError

    def truth_json(self) -> dict[str, Any]:
        """The exact truth, as written to ``truth.json``."""
        raise NotImplementedError

    def write(self, folder: str | Path) -> Path:
        """Write the world folder (``world.toml``, ``twin.obj``, ``lumen.stl``, ``truth.json``); returns world.toml."""
        out = Path(folder)
        toml = write_folder(self.spec, out, generator=self.label())
        (out / "truth.json").write_text(json.dumps(self.truth_json(), indent=1) + "\n", encoding="utf-8")
        return toml

    def world(self, folder: str | Path) -> World:
        """Write the world folder and load it back, validated like any world."""
        return load_world(self.write(folder))
