"""``autonav centerline`` and ``autonav plan``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from autonav.cli.common import EXIT_INFEASIBLE, arg_number, emit
from autonav.errors import InfeasibleRouteError, NoRouteError, WorldError

MESH_SUFFIXES = {".stl", ".obj", ".ply", ".off", ".glb", ".gltf"}
MM_PER_UNIT = {"mm": 1.0, "um": 1e-3, "cm": 10.0, "m": 1000.0, "in": 25.4}
# A lumen smaller than this across is almost surely a mesh in other units (a 5 mm bead
# needs a lumen wider than itself); said on stderr, never refused.
SMALL_LUMEN_MM = 1.0


def load_target(arg: str, mesh_units: str = "mm") -> tuple[Any, Any]:
    """(world or None, LumenMesh) from a world id/path or a mesh file, scaled to mm from ``mesh_units``."""
    from autonav.geometry import prepare_lumen, read_mesh
    from autonav.world import resolve_world

    p = Path(arg)
    if p.suffix.lower() in MESH_SUFFIXES:
        mesh = read_mesh(p)
        if mesh_units != "mm":
            mesh.apply_scale(MM_PER_UNIT[mesh_units])
        size = float(np.max(mesh.extents)) if len(mesh.vertices) else 0.0
        if mesh_units == "mm" and 0.0 < size < SMALL_LUMEN_MM:
            sys.stderr.write(
                f"autonav: note: {p.name} is only {size:.3g} mm across as read (meshes are read in mm); "
                f"if it is in metres, give --mesh-units m (or cm, um, in)\n"
            )
        return None, prepare_lumen(mesh, source=p.name)
    if mesh_units != "mm":
        raise ValueError(f"--mesh-units {mesh_units}: applies to a mesh file; {arg} is a world, whose meshes are in mm")
    w = resolve_world(arg)
    return w, w.lumen


def _mm(v: float, decimals: int = 1) -> str:
    """A length for the text output: ``decimals`` places, 3 significant digits where those would show 0."""
    return f"{v:.{decimals}f}" if abs(v) >= 10.0 ** (1 - decimals) else f"{v:.3g}"


def _graph(lumen: Any, pitch_mm: float | None = None) -> Any:
    from autonav.planning.centerline import CenterlineSettings, extract_centerline

    return extract_centerline(lumen, CenterlineSettings(pitch_mm=pitch_mm))


def cmd_centerline(a: argparse.Namespace) -> int:
    if a.html:
        from autonav.fileio import check_writable

        check_writable(a.html, "--html")  # before the extraction, not after
    world, lumen = load_target(a.target, a.mesh_units)
    cl = _graph(lumen, a.pitch_mm)
    out = cl.to_json()
    if a.html:
        from autonav.fileio import write_text_atomic
        from autonav.viz.meshcat_twin import TwinView

        if world is None:
            raise WorldError(a.target, "", "--html needs a world (a bare mesh has no twin to draw)")
        with TwinView(world) as view:
            sys.stderr.write(f"autonav centerline: meshcat server (for --html) listening on {view.url}\n")
            for i, (_u, _v, d) in enumerate(cl.graph.edges(data=True)):
                view.polyline(f"centerline/{i}", d["points_mm"], 0x000000)
            view.label_ends(cl)
            write_text_atomic(a.html, view.static_html(), "--html")
    if a.json:
        emit(out)
    else:
        print(
            f"{len(cl.endpoints)} endpoints, {len(cl.junctions)} junctions, {cl.graph.number_of_edges()} branches, "
            f"{cl.components} component(s), pitch {cl.pitch_mm:.3f} mm, {cl.seconds:.2f} s"
        )
        for rep in cl.repairs:
            print(f"  repaired: {rep}")
        for e in out["edges"]:
            print(f"  branch {e['u']}-{e['v']}: {_mm(e['length_mm'])} mm, min radius {_mm(e['min_radius_mm'], 2)} mm")
    return 0


def _point(world: Any, text: str, what: str) -> np.ndarray:
    parts = text.split(",")
    if len(parts) == 3:
        try:
            v = np.array([float(x) for x in parts])
        except ValueError:
            raise ValueError(f"--{what} {text!r}: expected X,Y,Z in mm or a point name") from None
        if not np.all(np.isfinite(v)):
            raise ValueError(f"--{what} {text!r}: coordinates must be finite")
        return v
    if world is None:
        raise ValueError(f"--{what} {text!r}: named points need a world; give X,Y,Z in mm for a bare mesh")
    return np.array(world.point(text).position_mm, float)


def cmd_plan(a: argparse.Namespace) -> int:
    from autonav.planning.route import RouteSettings, plan_route

    world, lumen = load_target(a.target, a.mesh_units)
    start = _point(world, a.start, "start")
    goal = _point(world, a.goal, "goal")
    if a.robot_diameter is not None:
        if not (a.robot_diameter >= 0 and np.isfinite(a.robot_diameter)):
            raise ValueError(f"--robot-diameter must be a non-negative number of mm, got {a.robot_diameter}")
        radius = 0.5 * a.robot_diameter
    else:
        radius = world.robot.radius_mm if world is not None else 0.0
    cl = _graph(lumen, a.pitch_mm)
    out: dict[str, Any] = {
        "feasible": False,
        "length_mm": None,
        "points_mm": [],
        "radius_mm": [],
        "moves_mm": [],
        "reason": "",
        "robot_radius_mm": radius,
    }
    try:
        r = plan_route(cl, start, goal, radius, RouteSettings(margin_mm=a.margin))
    except (InfeasibleRouteError, NoRouteError) as exc:
        out["reason"] = str(exc)
        if isinstance(exc, InfeasibleRouteError):
            out["narrowest_mm"] = list(exc.position_mm)
            out["narrowest_radius_mm"] = exc.radius_mm
            out["blocked_at_mm"] = list(getattr(exc, "blocked_at_mm", exc.position_mm))
        if a.json:
            emit(out)
        else:
            print(f"no feasible route: {exc}")
        return EXIT_INFEASIBLE
    out.update(
        feasible=True,
        length_mm=round(r.length_mm, 4),
        points_mm=np.round(r.points_mm, 4).tolist(),
        radius_mm=np.round(r.radius_mm, 4).tolist(),
        moves_mm=np.round(r.moves_mm, 4).tolist(),
        reason="route found",
        n_moves=r.n_moves,
        min_radius_mm=round(r.min_radius_mm, 4),
    )
    if a.json:
        emit(out)
    else:
        print(
            f"route: {r.length_mm:.1f} mm, {r.n_moves} straight move(s), narrowest lumen radius {r.min_radius_mm:.2f} mm"
        )
        for i, m in enumerate(r.moves_mm):
            print(f"  waypoint {i}: {np.round(m, 2).tolist()} mm")
    return 0


def _units_arg(p: Any) -> None:
    p.add_argument(
        "--mesh-units",
        choices=sorted(MM_PER_UNIT),
        default="mm",
        help="length unit of a mesh file, scaled to mm on reading (default mm); coordinates given stay in mm",
    )


def _pitch_arg(p: Any) -> None:
    p.add_argument(
        "--pitch-mm",
        type=arg_number(0, 50, lo_open=True, hi_open=True, unit="mm"),
        default=None,
        metavar="MM",
        help="voxel edge (default: a fifth of the thinnest channel, down to 1/3.2 of it in a large box, "
        "coarser where the voxel caps need it); finer resolves thin tips and twigs at more time and memory",
    )


def register(sub: Any) -> None:
    p = sub.add_parser("centerline", help="centerline graph of a world's lumen or a mesh file (mm)")
    p.add_argument("target", metavar="WORLD_OR_MESH")
    p.add_argument("--json", action="store_true")
    p.add_argument("--html", metavar="FILE", help="write the twin with its centerline as a static meshcat page")
    _pitch_arg(p)
    _units_arg(p)
    p.set_defaults(func=cmd_centerline)

    p = sub.add_parser("plan", help="plan a route; exit 0 found, 3 infeasible, 2 bad input")
    p.add_argument("target", metavar="WORLD_OR_MESH")
    p.add_argument("--start", required=True, help="X,Y,Z in mm or a point name")
    p.add_argument("--goal", required=True, help="X,Y,Z in mm or a point name")
    p.add_argument("--robot-diameter", type=arg_number(0, 1000, unit="mm"), default=None, metavar="MM")
    p.add_argument(
        "--margin",
        type=arg_number(0, 100, unit="mm"),
        default=0.1,
        metavar="MM",
        help="clearance beyond the robot radius",
    )
    _pitch_arg(p)
    _units_arg(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_plan)
