"""Generated mazes with exact truth: perfect or braided, flat or multi-level, square corridors on a grid.

A maze is a spanning tree of a ``levels`` x ``rows`` x ``cols`` grid of cells (recursive
backtracker, Prim, Kruskal or Wilson), optionally *braided*: a share of its dead ends gets one more
opening, so corridors form loops. Every opening is a straight corridor between two cell
centres: ``width_mm`` wide and ``height_mm`` high within a level, a vertical ``width_mm``
square shaft between levels ``level_mm`` apart (or round corridors and shafts, with a sphere
at every cell); so a dead end sticks out exactly one cell.
Cells are (level, row, col); START is (0, 0, 0), END (levels - 1, rows - 1, cols - 1).

The truth is exact, from the cell graph: the centerline (one straight piece per opening,
radius = half the smaller corridor side), its topology (ends, junctions, independent loops),
the shortest START -> END route and its length, the straight moves along it, the largest
robot diameter that fits every corridor, and the lumen's volume. Deterministic from the seed
(one NumPy generator), written as a world folder that ``autonav show`` opens.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import manifold3d as mf
import networkx as nx
import numpy as np

from autonav.errors import SettingsError
from autonav.worldgen.build import (
    SEGMENTS,
    GeneratedWorld,
    Piece,
    WorldSpec,
    box,
    check_seed,
    cone,
    imaging_for,
    shaft,
    union,
)

ALGORITHMS = ("backtracker", "prim", "kruskal", "wilson")
SHAPES = ("box", "round")
Cell = tuple[int, int, int]  # (level, row, col)


@dataclass(frozen=True)
class MazeParams:
    """A maze family member (mm, twin frame; the maze lies in z = 0).

    Attributes
    ----------
    rows, cols : int
        Cells along y and x (>= 2 each).
    levels : int
        Floors of cells (1-3) stacked along z, joined by shafts.
    level_mm : float
        Distance between floors (> height_mm).
    algorithm : {"backtracker", "prim", "kruskal", "wilson"}
        How the spanning tree is drawn: long winding corridors (backtracker), many short
        branches (Prim, Kruskal), or uniformly among all spanning trees (Wilson's loop-erased walks).
    braid : float
        Share of dead ends (other than START and END) that get one more opening, in [0, 1].
    cell_mm : float
        Distance between neighbouring cell centres.
    width_mm, height_mm : float
        Corridor cross-section (square corridors when equal); width < cell_mm.
    shape : {"box", "round"}
        Rectangular corridors, or round ones (cylinders of diameter ``width_mm`` joined by spheres
        at the cells; ``height_mm`` must equal ``width_mm``).
    robot_diameter_mm : float
        Diameter of the bead the world carries (must fit: < min(width, height)).
    """

    rows: int = 6
    cols: int = 8
    levels: int = 1
    level_mm: float = 12.0
    algorithm: str = "backtracker"
    braid: float = 0.0
    cell_mm: float = 12.0
    width_mm: float = 7.0
    height_mm: float = 7.0
    robot_diameter_mm: float = 5.0
    shape: str = "box"

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, int) and isinstance(self.cols, int) and self.rows >= 2 and self.cols >= 2):
            raise SettingsError(f"maze rows and cols must be integers >= 2, got {self.rows} x {self.cols}")
        if not (isinstance(self.levels, int) and 1 <= self.levels <= 3):
            raise SettingsError(f"levels must be an integer in [1, 3], got {self.levels!r}")
        if self.levels * self.rows * self.cols > 400:
            raise SettingsError(f"maze of {self.levels * self.rows * self.cols} cells is too large (at most 400 cells)")
        if self.algorithm not in ALGORITHMS:
            raise SettingsError(f"unknown maze algorithm {self.algorithm!r} ({', '.join(ALGORITHMS)})")
        if self.shape not in SHAPES:
            raise SettingsError(f"unknown corridor shape {self.shape!r} ({', '.join(SHAPES)})")
        if self.shape == "round" and self.height_mm != self.width_mm:
            raise SettingsError(f"round corridors: height_mm ({self.height_mm}) must equal width_mm ({self.width_mm})")
        if not (0.0 <= self.braid <= 1.0):
            raise SettingsError(f"braid must be in [0, 1], got {self.braid}")
        for name in ("cell_mm", "level_mm", "width_mm", "height_mm", "robot_diameter_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise SettingsError(f"{name} must be a positive number of mm, got {v}")
        if self.width_mm >= self.cell_mm:
            raise SettingsError(
                f"width_mm ({self.width_mm}) must be below cell_mm ({self.cell_mm}): walls between corridors"
            )
        if self.levels > 1 and self.level_mm <= self.height_mm:
            raise SettingsError(
                f"level_mm ({self.level_mm}) must exceed height_mm ({self.height_mm}): floors between levels"
            )
        if self.robot_diameter_mm >= min(self.width_mm, self.height_mm):
            raise SettingsError(
                f"robot_diameter_mm ({self.robot_diameter_mm}) must be below the corridor "
                f"({min(self.width_mm, self.height_mm)} mm)"
            )


@dataclass(frozen=True)
class MazeTruth:
    """What is exactly true of a generated maze (mm).

    Attributes
    ----------
    openings : list of ((l, r, c), (l, r, c))
        The corridors (and shafts) between cells.
    ends, junctions, loops : int
        Cells with one opening, cells with three or more, and independent cycles (E - V + 1).
    route_cells : list of (l, r, c)
        The shortest START -> END path through the cells.
    route_length_mm : float
        Its length along the centerline.
    route_moves : int
        Straight moves along it (direction changes + 1).
    max_robot_diameter_mm : float
        The largest ball that passes every corridor and turn: the smaller corridor side.
    volume_mm3 : float or None
        The lumen's volume: the cells' boxes, the corridors between them and the shafts' parts
        between floors (None for round corridors, whose union has no closed form).
    """

    openings: list[tuple[Cell, Cell]]
    ends: int
    junctions: int
    loops: int
    route_cells: list[Cell]
    route_length_mm: float
    route_moves: int
    max_robot_diameter_mm: float
    volume_mm3: float | None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["openings"] = [[list(a), list(b)] for a, b in self.openings]
        d["route_cells"] = [list(c) for c in self.route_cells]
        return d


def _neighbours(cell: Cell, p: MazeParams) -> list[Cell]:
    lv, r, c = cell
    out = [(lv + a, r + b, c + d) for a, b, d in ((0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1), (1, 0, 0), (-1, 0, 0))]
    return [x for x in out if 0 <= x[0] < p.levels and 0 <= x[1] < p.rows and 0 <= x[2] < p.cols]


def _spanning_tree(p: MazeParams, rng: np.random.Generator) -> nx.Graph:
    g = nx.Graph()
    cells = [(lv, r, c) for lv in range(p.levels) for r in range(p.rows) for c in range(p.cols)]
    g.add_nodes_from(cells)
    if p.algorithm == "backtracker":
        start = cells[int(rng.integers(len(cells)))]
        seen, stack = {start}, [start]
        while stack:
            cur = stack[-1]
            free = [n for n in _neighbours(cur, p) if n not in seen]
            if not free:
                stack.pop()
                continue
            nxt = free[int(rng.integers(len(free)))]
            g.add_edge(cur, nxt)
            seen.add(nxt)
            stack.append(nxt)
    elif p.algorithm == "prim":  # grow one region, opening a random wall on its border each time
        start = cells[int(rng.integers(len(cells)))]
        seen = {start}
        border = [(start, n) for n in _neighbours(start, p)]
        while border:
            a, b = border.pop(int(rng.integers(len(border))))
            if b in seen:
                continue
            g.add_edge(a, b)
            seen.add(b)
            border.extend((b, n) for n in _neighbours(b, p) if n not in seen)
    elif p.algorithm == "wilson":  # loop-erased random walks into the tree: uniform spanning trees
        visit = [cells[int(k)] for k in rng.permutation(len(cells))]
        in_tree = {visit[0]}
        for cell in visit[1:]:
            if cell in in_tree:
                continue
            exit_to: dict[Cell, Cell] = {}
            cur = cell
            while cur not in in_tree:  # the last exit from each cell erases the loops
                nb = _neighbours(cur, p)
                exit_to[cur] = nb[int(rng.integers(len(nb)))]
                cur = exit_to[cur]
            cur = cell
            while cur not in in_tree:
                g.add_edge(cur, exit_to[cur])
                in_tree.add(cur)
                cur = exit_to[cur]
    else:  # Kruskal: walls in random order, opened when they join two separate regions
        walls = [(a, b) for a in cells for b in _neighbours(a, p) if a < b]
        order = rng.permutation(len(walls))
        parent = {c: c for c in cells}

        def root(c: Cell) -> Cell:
            while parent[c] != c:
                parent[c] = parent[parent[c]]
                c = parent[c]
            return c

        for i in order:
            a, b = walls[int(i)]
            ra, rb = root(a), root(b)
            if ra != rb:
                parent[ra] = rb
                g.add_edge(a, b)
    return g


def _braid(g: nx.Graph, p: MazeParams, rng: np.random.Generator, keep: set[Cell]) -> None:
    """Open one more wall at a share ``braid`` of the dead ends (not START or END), preferring another dead end."""
    dead = sorted(c for c in g.nodes if g.degree(c) == 1 and c not in keep)
    for c in [dead[int(i)] for i in rng.permutation(len(dead))]:
        if g.degree(c) != 1 or rng.random() >= p.braid:
            continue  # opened already by a neighbour's braiding, or not drawn
        closed = [n for n in _neighbours(c, p) if not g.has_edge(c, n)]
        if not closed:
            continue
        pref = [n for n in closed if g.degree(n) == 1] or closed
        g.add_edge(c, pref[int(rng.integers(len(pref)))])


def _moves(cells: list[Cell]) -> int:
    dirs = [tuple(y - x for x, y in zip(a, b, strict=True)) for a, b in zip(cells[:-1], cells[1:], strict=True)]
    return 1 + sum(1 for d0, d1 in zip(dirs[:-1], dirs[1:], strict=True) if d0 != d1) if dirs else 0


@dataclass(frozen=True)
class GeneratedMaze(GeneratedWorld):
    """A generated maze: its world (to write or load) and its exact truth."""

    params: MazeParams
    seed: int
    spec: WorldSpec
    truth: MazeTruth

    def label(self) -> str:
        return f"autonav.worldgen.maze (seed {self.seed})"

    def truth_json(self) -> dict[str, Any]:
        return {"params": asdict(self.params), "seed": self.seed, **self.truth.to_json()}


def generate_maze(params: MazeParams | None = None, seed: int = 0) -> GeneratedMaze:
    """A maze of the family ``params`` drawn with ``seed`` (same inputs: byte-identical files)."""
    p = params or MazeParams()
    rng = np.random.default_rng([check_seed(seed), 0x3A2E])
    start, end = (0, 0, 0), (p.levels - 1, p.rows - 1, p.cols - 1)
    g = _spanning_tree(p, rng)
    if p.braid > 0:
        _braid(g, p, rng, {start, end})
    openings = sorted(tuple(sorted(e)) for e in g.edges)  # type: ignore[misc]

    def xyz(c: Cell) -> tuple[float, float, float]:
        return (c[2] * p.cell_mm, c[1] * p.cell_mm, c[0] * p.level_mm)

    hw, hh = 0.5 * p.width_mm, 0.5 * p.height_mm
    if p.shape == "round":  # cylinders between cell centres, a sphere at every cell (the turns)
        lumen = union(
            [cone(xyz(a), xyz(b), hw, hw) for a, b in openings]
            + [mf.Manifold.sphere(hw, SEGMENTS).translate(xyz(c)) for c in g.nodes]
        )
        r_in = hw * math.cos(math.pi / SEGMENTS)  # the polygonal section's inscribed radius
    else:
        lumen = union(
            [shaft(xyz(a), xyz(b), hw, hh) if a[0] != b[0] else box(xyz(a), xyz(b), hw, hh) for a, b in openings]
        )
        r_in = 0.5 * min(p.width_mm, p.height_mm)
    n_shafts = sum(1 for a, b in openings if a[0] != b[0])
    route = nx.shortest_path(g, start, end)
    truth = MazeTruth(
        openings=openings,  # type: ignore[arg-type]
        ends=sum(1 for c in g.nodes if g.degree(c) == 1),
        junctions=sum(1 for c in g.nodes if g.degree(c) >= 3),
        loops=g.number_of_edges() - g.number_of_nodes() + nx.number_connected_components(g),
        route_cells=route,
        route_length_mm=sum(
            p.level_mm if a[0] != b[0] else p.cell_mm for a, b in zip(route[:-1], route[1:], strict=True)
        ),
        route_moves=_moves(route),
        max_robot_diameter_mm=round(2 * r_in, 6),
        volume_mm3=None
        if p.shape == "round"
        else (
            g.number_of_nodes() * p.width_mm**2 * p.height_mm
            + (len(openings) - n_shafts) * p.width_mm * (p.cell_mm - p.width_mm) * p.height_mm
            + n_shafts * p.width_mm**2 * (p.level_mm - p.height_mm)
        ),
    )
    kind = "braided" if p.braid > 0 else "perfect"
    size = f"{p.rows}x{p.cols}" + (f"x{p.levels}" if p.levels > 1 else "")
    mid = f"maze-{p.algorithm}-{size}-b{int(round(100 * p.braid))}{'-round' if p.shape == 'round' else ''}-s{seed}"
    lo = (-p.cell_mm, -p.cell_mm, 0.0)
    spec = WorldSpec(
        id=mid,
        title=f"Generated {kind} maze, {p.rows} x {p.cols} cells x {p.levels} level(s) ({p.algorithm}, seed {seed})",
        description=(
            f"{p.cell_mm:g} mm cells, {p.width_mm:g} x {p.height_mm:g} mm corridors; "
            f"shortest route {truth.route_length_mm:g} mm in {truth.route_moves} straight moves."
        ),
        robot={
            "kind": "bead",
            "diameter_mm": p.robot_diameter_mm,
            "magnetic_moment_A_m2": 0.069,
            "density_kg_m3": 7500.0,
        },
        start=("START", xyz(start)),
        goals=[("END", xyz(end))],
        fiducials=[
            ("F1", lo, 3.0),
            ("F2", (p.cols * p.cell_mm, -p.cell_mm, 0.0), 3.0),
            ("F3", (-p.cell_mm, p.rows * p.cell_mm, 0.0), 3.0),
        ],
        imaging=imaging_for(
            lumen.bounds, round(max(0.1, (p.cols + 1.5) * p.cell_mm / 600.0, (p.rows + 1.5) * p.cell_mm / 440.0), 4)
        ),
        pieces=[Piece(xyz(a), xyz(b), r_in, r_in) for a, b in openings],
        lumen=lumen,
        block_margin_mm=10.0,
        write_lumen=True,
        extra={
            "maze": {
                "rows": p.rows,
                "cols": p.cols,
                "levels": p.levels,
                "algorithm": p.algorithm,
                "shape": p.shape,
                "braid": p.braid,
                "grid_pitch_mm": p.cell_mm,
                "solution_moves": truth.route_moves,
                "route_length_mm": truth.route_length_mm,
                "dead_ends": truth.ends,
                "junctions": truth.junctions,
                "loops": truth.loops,
            }
        },
    )
    return GeneratedMaze(p, seed, spec, truth)
