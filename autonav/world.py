"""Worlds: a phantom or anatomy, its robot, imaging and magnet set-up, as TOML + meshes.

A world lives in ``worlds/<id>/world.toml`` beside its meshes. Loading
validates everything and raises :class:`~autonav.errors.WorldError` naming the
file, the key and the problem. Worlds are data only (TOML and meshes).
Units: mm and degrees in the twin frame, SI for magnetic and material values
(A m^2, kg/m^3, Pa s) as each key's suffix says.
"""

from __future__ import annotations

import importlib.util
import math
import os
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from autonav.errors import MeshError, UnknownWorldError, WorldError
from autonav.geometry import LumenGeometry, LumenMesh, lumen_geometry, prepare_lumen, read_mesh, winding_number
from autonav.validate import MAX_PULSE_RATE_PPS, MAX_WORLD_IMAGE_SIDE_PX, range_text

ROBOT_KINDS = ("helix", "bead")
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class RobotSpec:
    """The robot a world is made for.

    Attributes
    ----------
    kind : {"helix", "bead"}
    diameter_mm : float
        Outer diameter (helix envelope or bead), mm.
    length_mm : float
        Body length along the helix axis (the diameter for a bead), mm.
    pitch_mm : float
        Helix pitch, mm (0 for a bead).
    magnetic_moment_A_m2 : float
        Magnitude of the robot's moment, A m^2.
    density_kg_m3 : float
        Mean density, kg/m^3.
    handedness : int
        +1 right-handed helix, -1 left-handed (1 for a bead).
    """

    kind: str
    diameter_mm: float
    length_mm: float
    pitch_mm: float
    magnetic_moment_A_m2: float
    density_kg_m3: float
    handedness: int = 1
    mm_per_rev: float = 0.0
    rot_drag_N_m_s: float = 0.0

    @property
    def radius_mm(self) -> float:
        return 0.5 * self.diameter_mm


@dataclass(frozen=True)
class NamedPoint:
    name: str
    position_mm: tuple[float, float, float]


@dataclass(frozen=True)
class Fiducial:
    name: str
    position_mm: tuple[float, float, float]
    diameter_mm: float


@dataclass(frozen=True)
class CArmSpec:
    """A cone-beam C-arm (``[imaging.carm]``): X-rays from a point source, magnified by depth.

    The image keeps the parallel set-up's framing in the isocenter's plane: a pixel there is
    ``pixel_size_mm`` and the isocenter images where the parallel camera would put it
    (:func:`autonav.perception.carm.world_carm` derives the detector's pixel and principal point).

    Attributes
    ----------
    sid_mm : float
        Source to detector distance, mm.
    sod_mm : float
        Source to isocenter distance, mm (< ``sid_mm``); the magnification there is sid / sod.
    lao_deg, cranial_deg : float
        C-arm angles, degrees (:mod:`autonav.perception.carm`).
    isocenter_mm : (3,) float or None
        The point the C-arm turns about, mm, twin frame (None: the lumen's bounding-box centre).
    """

    sid_mm: float
    sod_mm: float
    lao_deg: float = 0.0
    cranial_deg: float = 0.0
    isocenter_mm: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ImagingSpec:
    """Simulated C-arm set-up: a parallel projection along the twin's -z axis, or a cone beam (``carm``).

    Attributes
    ----------
    pixel_size_mm : float
        Size of one image pixel at the phantom, mm/px.
    image_size_px : (int, int)
        Width, height, px.
    phantom_origin_px : (float, float)
        Image position of the twin origin, px (x right, y down).
    rotation_deg : float
        In-plane rotation of the twin x axis in the image, degrees.
    pulse_rate_pps : float
        X-ray pulses per second.
    carm : CArmSpec or None
        A cone-beam C-arm instead of the parallel projection (optional ``[imaging.carm]`` table).
    """

    pixel_size_mm: float
    image_size_px: tuple[int, int]
    phantom_origin_px: tuple[float, float]
    rotation_deg: float
    pulse_rate_pps: float
    carm: CArmSpec | None = None


@dataclass(frozen=True)
class MagnetSpec:
    """The spinning permanent magnet on the arm's flange (SI magnetic units)."""

    moment_A_m2: float
    diameter_mm: float
    length_mm: float
    max_frequency_hz: float


@dataclass(frozen=True)
class ArmSpec:
    """The arm that carries the magnet, twin frame."""

    base_mm: tuple[float, float, float]
    reach_mm: float
    max_speed_mm_s: float
    max_axis_rate_rad_s: float
    min_magnet_distance_mm: float
    lag_s: float
    home_mm: tuple[float, float, float]


@dataclass(frozen=True)
class FluidSpec:
    viscosity_Pa_s: float
    density_kg_m3: float


@dataclass(frozen=True)
class TruthPiece:
    """One straight or conical piece of a generated world's true centerline, mm."""

    start_mm: tuple[float, float, float]
    end_mm: tuple[float, float, float]
    radius_start_mm: float
    radius_end_mm: float


@dataclass(frozen=True)
class World:
    """A validated world. Build with :func:`load_world`.

    Geometry derived from the meshes (lumen, SDF) is computed once on first use
    and cached read-only.
    """

    id: str
    title: str
    description: str
    path: Path
    twin_mesh_path: Path | None
    lumen_mesh_path: Path | None
    robot: RobotSpec
    start: NamedPoint
    goals: tuple[NamedPoint, ...]
    fiducials: tuple[Fiducial, ...]
    imaging: ImagingSpec
    magnet: MagnetSpec
    arm: ArmSpec
    fluid: FluidSpec
    truth_centerline: tuple[TruthPiece, ...]
    _lumen: LumenMesh = field(repr=False, compare=False)

    @property
    def lumen(self) -> LumenMesh:
        """The closed lumen surface (repaired; see ``lumen.repairs``)."""
        return self._lumen

    @cached_property
    def geometry(self) -> LumenGeometry:
        """Voxel mask and signed-distance field of the lumen (cached)."""
        return lumen_geometry(self._lumen)

    def goal(self, name: str) -> NamedPoint:
        for g in self.goals:
            if g.name == name:
                return g
        raise WorldError(str(self.path), "goals", f"no goal named {name!r} (have {[g.name for g in self.goals]})")

    def point(self, name: str) -> NamedPoint:
        """A named start, goal or fiducial."""
        if name == self.start.name:
            return self.start
        for g in self.goals:
            if g.name == name:
                return g
        for f in self.fiducials:
            if f.name == name:
                return NamedPoint(f.name, f.position_mm)
        names = [self.start.name] + [g.name for g in self.goals]
        raise WorldError(str(self.path), "", f"no point named {name!r} (have {names})")

    def _imaging_summary(self) -> dict[str, Any]:
        im = self.imaging
        out: dict[str, Any] = {
            "projection": "parallel" if im.carm is None else "cone-beam",
            "pixel_size_mm": im.pixel_size_mm,
            "image_size_px": list(im.image_size_px),
            "pulse_rate_pps": im.pulse_rate_pps,
        }
        if im.carm is not None:
            c = im.carm
            out.update(sid_mm=c.sid_mm, sod_mm=c.sod_mm, lao_deg=c.lao_deg, cranial_deg=c.cranial_deg)
        return out

    def summary(self) -> dict[str, Any]:
        """JSON-ready description (the shape ``autonav worlds --json`` prints)."""
        m = self._lumen.mesh
        return {
            "id": self.id,
            "title": self.title,
            "path": str(self.path),
            "robot": {
                "kind": self.robot.kind,
                "diameter_mm": self.robot.diameter_mm,
                "length_mm": self.robot.length_mm,
            },
            "start": {"name": self.start.name, "position_mm": list(self.start.position_mm)},
            "goals": [g.name for g in self.goals],
            "goal_positions_mm": {g.name: list(g.position_mm) for g in self.goals},
            "fiducials": [f.name for f in self.fiducials],
            "imaging": self._imaging_summary(),
            "mesh": {
                "twin": self.twin_mesh_path.name if self.twin_mesh_path else None,
                "lumen": self.lumen_mesh_path.name if self.lumen_mesh_path else None,
                "vertices": int(len(m.vertices)),
                "faces": int(len(m.faces)),
                "watertight": bool(m.is_watertight),
                "volume_mm3": round(float(m.volume), 3),
                "bounds_mm": np.round(m.bounds, 3).tolist(),
                "components": self._lumen.n_components,
                "repairs": list(self._lumen.repairs),
            },
        }


# ---------------------------------------------------------------------------
# Validation helpers: each names the file and the key.


class _Reader:
    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self.data = data

    def err(self, key: str, problem: str) -> WorldError:
        return WorldError(str(self.path), key, problem)

    def table(self, key: str, required: bool = True) -> dict[str, Any]:
        v = self.data.get(key)
        if v is None:
            if required:
                raise self.err(key, "missing table")
            return {}
        if not isinstance(v, dict):
            raise self.err(key, "must be a table")
        return v

    def get(self, tbl: dict[str, Any], prefix: str, key: str, default: Any = ...) -> Any:
        if key not in tbl:
            if default is ...:
                raise self.err(f"{prefix}.{key}", "missing key")
            return default
        return tbl[key]

    def num(
        self,
        tbl: dict[str, Any],
        prefix: str,
        key: str,
        default: Any = ...,
        *,
        positive: bool = True,
        allow_zero: bool = False,
        hi: float = math.inf,
        lo: float = -math.inf,
        unit: str = "",
    ) -> float:
        v = self.get(tbl, prefix, key, default)
        k = f"{prefix}.{key}"
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(k, f"must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise self.err(k, f"must be finite, got {v}")
        if positive and (v < 0 or (v == 0 and not allow_zero)):
            raise self.err(k, f"must be {'non-negative' if allow_zero else 'positive'}, got {v:g}")
        if v > hi or v < lo:
            lo_s = lo if lo > -math.inf else (0.0 if positive else -math.inf)
            raise self.err(
                k,
                f"must be in {range_text(lo_s, hi, positive and not allow_zero and lo == -math.inf, False, unit)}, got {v:g}",
            )
        return v

    def vec(self, tbl: dict[str, Any], prefix: str, key: str, n: int = 3, default: Any = ...) -> tuple[float, ...]:
        v = self.get(tbl, prefix, key, default)
        k = f"{prefix}.{key}"
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise self.err(k, f"must be a list of {n} numbers, got {v!r}")
        out = []
        for x in v:
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)):
                raise self.err(k, f"must hold finite numbers, got {v!r}")
            out.append(float(x))
        return tuple(out)

    def text(self, tbl: dict[str, Any], prefix: str, key: str, default: Any = ...) -> str:
        v = self.get(tbl, prefix, key, default)
        if not isinstance(v, str) or not v:
            raise self.err(f"{prefix}.{key}", f"must be a non-empty string, got {v!r}")
        return v


def _load_meshes(r: _Reader, base: Path) -> tuple[Path | None, Path | None, LumenMesh]:
    meshes = r.table("meshes")
    twin = meshes.get("twin")
    lumen = meshes.get("lumen")
    if twin is None and lumen is None:
        raise r.err("meshes", "needs 'twin' and/or 'lumen'")
    paths: dict[str, Path | None] = {}
    for key, name in (("twin", twin), ("lumen", lumen)):
        if name is None:
            paths[key] = None
            continue
        if not isinstance(name, str) or not name:
            raise r.err(f"meshes.{key}", f"must be a file name, got {name!r}")
        p = (base / name).resolve()
        if base.resolve() not in p.parents:
            raise r.err(f"meshes.{key}", f"{name!r} points outside the world folder")
        if not p.is_file():
            raise r.err(f"meshes.{key}", f"mesh file {name!r} not found")
        paths[key] = p
    # Prefer the lumen file; otherwise extract the cavity from the twin block.
    key = "lumen" if paths["lumen"] is not None else "twin"
    src = paths[key]
    assert_path = src if src is not None else base
    try:
        raw = read_mesh(assert_path)
        lm = prepare_lumen(raw, source=assert_path.name, cavity=(key == "twin"), cap_open_ends=False)
    except MeshError as exc:
        raise r.err(f"meshes.{key}", str(exc)) from None
    if not lm.mesh.is_watertight:
        raise r.err(f"meshes.{key}", "lumen is not watertight")
    return paths["twin"], paths["lumen"], lm


def _robot(r: _Reader) -> RobotSpec:
    t = r.table("robot")
    kind = r.text(t, "robot", "kind")
    if kind not in ROBOT_KINDS:
        raise r.err("robot.kind", f"unknown robot kind {kind!r} (known: {', '.join(ROBOT_KINDS)})")
    d = r.num(t, "robot", "diameter_mm", hi=100.0, unit="mm")
    length = r.num(t, "robot", "length_mm", d, hi=1000.0, unit="mm")
    pitch = r.num(t, "robot", "pitch_mm", 0.0, allow_zero=kind == "bead")
    hand = t.get("handedness", 1)
    if isinstance(hand, bool) or hand not in (1, -1):  # TOML true == 1 in Python: not a handedness
        raise r.err("robot.handedness", f"must be 1 (right) or -1 (left), got {hand!r}")
    return RobotSpec(
        kind=kind,
        diameter_mm=d,
        length_mm=length,
        pitch_mm=pitch,
        magnetic_moment_A_m2=r.num(t, "robot", "magnetic_moment_A_m2"),
        density_kg_m3=r.num(t, "robot", "density_kg_m3"),
        handedness=int(hand),
        mm_per_rev=r.num(t, "robot", "mm_per_rev", 0.0, allow_zero=True),
        rot_drag_N_m_s=r.num(t, "robot", "rot_drag_N_m_s", 0.0, allow_zero=True),
    )


def _points(r: _Reader) -> tuple[NamedPoint, tuple[NamedPoint, ...]]:
    s = r.table("start")
    start = NamedPoint(r.text(s, "start", "name", "START"), r.vec(s, "start", "position_mm"))  # type: ignore[arg-type]
    goals_raw = r.data.get("goals")
    if not isinstance(goals_raw, list) or not goals_raw:
        raise r.err("goals", "needs at least one [[goals]] entry")
    goals = []
    names = {start.name}
    for i, g in enumerate(goals_raw):
        if not isinstance(g, dict):
            raise r.err(f"goals[{i}]", "must be a table")
        name = r.text(g, f"goals[{i}]", "name")
        if name in names:
            raise r.err(f"goals[{i}].name", f"duplicate point name {name!r}")
        names.add(name)
        goals.append(NamedPoint(name, r.vec(g, f"goals[{i}]", "position_mm")))  # type: ignore[arg-type]
    return start, tuple(goals)


def _fiducials(r: _Reader) -> tuple[Fiducial, ...]:
    raw = r.data.get("fiducials", [])
    if not isinstance(raw, list):
        raise r.err("fiducials", "must be an array of tables")
    out = []
    for i, f in enumerate(raw):
        if not isinstance(f, dict):
            raise r.err(f"fiducials[{i}]", "must be a table")
        out.append(
            Fiducial(
                r.text(f, f"fiducials[{i}]", "name"),
                r.vec(f, f"fiducials[{i}]", "position_mm"),  # type: ignore[arg-type]
                r.num(f, f"fiducials[{i}]", "diameter_mm", 2.0, hi=1000.0, unit="mm"),
            )
        )
    if len(out) < 2:
        raise r.err("fiducials", f"needs at least 2 fiducials for calibration, got {len(out)}")
    return tuple(out)


def _imaging(r: _Reader) -> ImagingSpec:
    t = r.table("imaging")
    size = r.vec(t, "imaging", "image_size_px", 2)
    if any(s < 16 or s > MAX_WORLD_IMAGE_SIDE_PX or s != int(s) for s in size):
        raise r.err(
            "imaging.image_size_px",
            f"must be two integers in [16, {MAX_WORLD_IMAGE_SIDE_PX}] px, got {list(size)}",
        )
    return ImagingSpec(
        pixel_size_mm=r.num(t, "imaging", "pixel_size_mm", hi=100.0, unit="mm"),
        image_size_px=(int(size[0]), int(size[1])),
        phantom_origin_px=r.vec(t, "imaging", "phantom_origin_px", 2),  # type: ignore[arg-type]
        rotation_deg=r.num(t, "imaging", "rotation_deg", 0.0, positive=False, lo=-360.0, hi=360.0, unit="deg"),
        # The simulator steps once per pulse: a rate beyond a C-arm's would make a run of
        # seconds take millions of steps (1e6 pps never ended).
        pulse_rate_pps=r.num(t, "imaging", "pulse_rate_pps", 15.0, lo=0.5, hi=MAX_PULSE_RATE_PPS, unit="pps"),
        carm=_carm(r, t),
    )


def _carm(r: _Reader, imaging: dict[str, Any]) -> CArmSpec | None:
    c = imaging.get("carm")
    if c is None:
        return None
    if not isinstance(c, dict):
        raise r.err("imaging.carm", "must be a table")
    pre = "imaging.carm"
    known = {"sid_mm", "sod_mm", "lao_deg", "cranial_deg", "isocenter_mm"}
    extra = sorted(set(c) - known)
    if extra:
        raise r.err(f"{pre}.{extra[0]}", f"unknown key (known: {', '.join(sorted(known))})")
    sid = r.num(c, pre, "sid_mm", hi=1e5, unit="mm")
    sod = r.num(c, pre, "sod_mm", hi=1e5, unit="mm")
    if not sod < sid:
        raise r.err(
            f"{pre}.sod_mm",
            f"must be less than sid_mm ({sid:g} mm): the patient lies between source and detector, got {sod:g}",
        )
    iso = r.vec(c, pre, "isocenter_mm") if "isocenter_mm" in c else None
    return CArmSpec(
        sid_mm=sid,
        sod_mm=sod,
        lao_deg=r.num(c, pre, "lao_deg", 0.0, positive=False, lo=-120.0, hi=120.0, unit="deg"),
        cranial_deg=r.num(c, pre, "cranial_deg", 0.0, positive=False, lo=-60.0, hi=60.0, unit="deg"),
        isocenter_mm=iso,  # type: ignore[arg-type]
    )


def _magnet_arm(r: _Reader) -> tuple[MagnetSpec, ArmSpec]:
    m = r.table("magnet")
    a = r.table("arm")
    magnet = MagnetSpec(
        moment_A_m2=r.num(m, "magnet", "moment_A_m2"),
        diameter_mm=r.num(m, "magnet", "diameter_mm"),
        length_mm=r.num(m, "magnet", "length_mm"),
        max_frequency_hz=r.num(m, "magnet", "max_frequency_hz", 100.0, hi=1000.0, unit="Hz"),
    )
    base = r.vec(a, "arm", "base_mm")
    arm = ArmSpec(
        base_mm=base,  # type: ignore[arg-type]
        reach_mm=r.num(a, "arm", "reach_mm"),
        max_speed_mm_s=r.num(a, "arm", "max_speed_mm_s"),
        max_axis_rate_rad_s=r.num(a, "arm", "max_axis_rate_rad_s"),
        min_magnet_distance_mm=r.num(a, "arm", "min_magnet_distance_mm"),
        lag_s=r.num(a, "arm", "lag_s", 0.03, allow_zero=True, hi=10.0, unit="s"),
        home_mm=r.vec(a, "arm", "home_mm"),  # type: ignore[arg-type]
    )
    if np.linalg.norm(np.subtract(arm.home_mm, base)) > arm.reach_mm:
        raise r.err("arm.home_mm", f"home pose is beyond the arm's reach of {arm.reach_mm:g} mm")
    return magnet, arm


def _truth(r: _Reader) -> tuple[TruthPiece, ...]:
    t = r.data.get("truth", {})
    pieces = t.get("centerline", []) if isinstance(t, dict) else None
    if not isinstance(pieces, list):
        raise r.err("truth.centerline", "must be an array of tables")
    out = []
    for i, p in enumerate(pieces):
        k = f"truth.centerline[{i}]"
        if not isinstance(p, dict):
            raise r.err(k, f"must be a table with start_mm, end_mm, radius_start_mm, radius_end_mm, got {p!r}")
        out.append(
            TruthPiece(
                r.vec(p, k, "start_mm"),  # type: ignore[arg-type]
                r.vec(p, k, "end_mm"),  # type: ignore[arg-type]
                r.num(p, k, "radius_start_mm"),
                r.num(p, k, "radius_end_mm"),
            )
        )
    return tuple(out)


def load_world(path: str | Path) -> World:
    """Load and validate ``world.toml`` (or a folder holding one).

    Raises
    ------
    WorldError
        Naming the file, the key and the problem.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "world.toml"
    if not p.is_file():
        raise WorldError(str(p), "", "world file not found")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise WorldError(str(p), "", f"is not valid TOML ({exc})") from None
    r = _Reader(p, data)
    schema = data.get("schema", SCHEMA_VERSION)
    if schema != SCHEMA_VERSION:
        raise r.err("schema", f"unsupported schema {schema!r} (this autonav reads {SCHEMA_VERSION})")
    wid = r.text(data, "", "id") if "id" in data else None
    if wid is None:
        raise r.err("id", "missing key")
    units = data.get("units", "mm")
    if units != "mm":
        raise r.err("units", f"only 'mm' is supported, got {units!r}")
    robot = _robot(r)
    start, goals = _points(r)
    fiducials = _fiducials(r)
    imaging = _imaging(r)
    magnet, arm = _magnet_arm(r)
    ft = r.table("fluid", required=False)
    fluid = FluidSpec(r.num(ft, "fluid", "viscosity_Pa_s", 1.0e-3), r.num(ft, "fluid", "density_kg_m3", 1000.0))
    truth = _truth(r)
    twin_p, lumen_p, lumen = _load_meshes(r, p.parent)
    # Points must lie in the lumen: check with the exact wall distance + inside test.
    pts = np.array([start.position_mm] + [g.position_mm for g in goals])
    inside = winding_number(lumen.mesh, pts) > 0.5
    keys = ["start.position_mm"] + [f"goals[{i}].position_mm" for i in range(len(goals))]
    for k, ok, q in zip(keys, inside, pts, strict=True):
        if not ok:
            import trimesh

            d = float(np.abs(trimesh.proximity.signed_distance(lumen.mesh, q[None]))[0])
            raise r.err(k, f"point {q.tolist()} lies outside the lumen ({d:.2f} mm from the wall)")
    return World(
        id=wid,
        title=str(data.get("title", wid)),
        description=str(data.get("description", "")),
        path=p,
        twin_mesh_path=twin_p,
        lumen_mesh_path=lumen_p,
        robot=robot,
        start=start,
        goals=goals,
        fiducials=fiducials,
        imaging=imaging,
        magnet=magnet,
        arm=arm,
        fluid=fluid,
        truth_centerline=truth,
        _lumen=lumen,
    )


def worlds_dir() -> Path:
    """Folder of the built-in worlds (installed as the package data ``autonav.builtin_worlds``)."""
    try:
        spec = importlib.util.find_spec("autonav.builtin_worlds")
    except ModuleNotFoundError:
        spec = None
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    # A source tree on sys.path without an install: worlds/ beside the package.
    return Path(__file__).resolve().parent.parent / "worlds"


def world_search_path() -> list[Path]:
    """Folders searched for a world id: each folder in ``$AUTONAV_WORLDS`` (os.pathsep-separated), then the built-ins."""
    extra = [Path(p) for p in os.environ.get("AUTONAV_WORLDS", "").split(os.pathsep) if p]
    return [*extra, worlds_dir()]


def list_world_ids() -> list[str]:
    """Ids of every world on :func:`world_search_path` (a folder earlier on the path wins)."""
    ids: set[str] = set()
    for d in world_search_path():
        if d.is_dir():
            ids.update(p.parent.name for p in d.glob("*/world.toml"))
    return sorted(ids)


def resolve_world(name: str | Path) -> World:
    """Load a world by id (``maze-v1``) or by path to a world.toml or its folder."""
    p = Path(name)
    if p.suffix == ".toml" or p.is_dir() or os.sep in str(name):
        return load_world(p)
    for d in world_search_path():
        cand = d / str(name) / "world.toml"
        if cand.is_file():
            return load_world(cand)
    raise UnknownWorldError(f"unknown world {str(name)!r} (built-in: {', '.join(list_world_ids()) or 'none'})")
