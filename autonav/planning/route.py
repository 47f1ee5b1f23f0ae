"""Route planning on the centerline graph, with feasibility by robot size.

Start and goal are snapped to the nearest centerline *point* (never to the nearest node,
which gives wrong routes in long branches). A branch is passable only where the lumen
radius is at least the robot radius plus a margin; the route's straight-move
decomposition keeps the robot's clearance to the wall.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Protocol

import networkx as nx
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.errors import InfeasibleRouteError, NoRouteError, PointOutsideLumenError, SettingsError
from autonav.messages import Route
from autonav.planning.centerline import CenterlineGraph

FloatArray = NDArray[np.float64]


class HasRadius(Protocol):
    @property
    def radius_mm(self) -> float: ...


@dataclass(frozen=True)
class RouteSettings:
    """Settings of :func:`plan_route`.

    Attributes
    ----------
    margin_mm : float
        Clearance beyond the robot radius, mm.
    spacing_mm : float
        Point spacing of the route polyline, mm.
    check_step_mm : float
        Sampling step when checking that a straight move stays inside the lumen, mm
        (the SDF is trilinear between voxel centres, so about half a voxel suffices).
    move_tolerance_mm : float
        How far a straight move may stray from the centerline (outside the corners it
        replaces), mm: the moves run down the middle of the lumen, not from wall to wall,
        wherever that takes no more moves than wall to wall.
    """

    margin_mm: float = 0.1
    spacing_mm: float = 0.5
    check_step_mm: float = 0.5
    move_tolerance_mm: float = 0.25

    def __post_init__(self) -> None:
        if self.margin_mm < 0:
            raise SettingsError(f"margin_mm must be >= 0, got {self.margin_mm}")
        if self.spacing_mm <= 0 or self.check_step_mm <= 0 or self.move_tolerance_mm <= 0:
            raise SettingsError("spacing_mm, check_step_mm and move_tolerance_mm must be positive")


class RouteIndex:
    """Point-level index of a graph's centerline polylines and its shortest node-to-node paths.

    Built once per graph (:meth:`of` keeps it on the graph object, so it lives and dies with
    the graph; no process-wide cache) and shared read-only; the shortest paths for each
    clearance are computed on first use under a lock, so threads may plan on one graph.
    """

    def __init__(self, cl: CenterlineGraph) -> None:
        edges = list(cl.graph.edges(keys=True))
        pts, eo, po = [], [], []
        for e, (u, v, k) in enumerate(edges):
            p = cl.graph.edges[u, v, k]["points_mm"]
            pts.append(p)
            eo.append(np.full(len(p), e))
            po.append(np.arange(len(p)))
        if not pts:
            raise NoRouteError("the centerline graph has no branches to plan on")
        self.tree = cKDTree(np.vstack(pts))
        self.edge_of: NDArray[np.int64] = np.concatenate(eo)
        self.pos_of: NDArray[np.int64] = np.concatenate(po)
        self.edges: list[tuple[int, int, int]] = edges
        self._apsp: dict[float, tuple[dict, dict]] = {}
        self._lock = threading.Lock()

    @classmethod
    def of(cls, cl: CenterlineGraph) -> RouteIndex:
        """The graph's index, built on first use and kept on the graph."""
        with _BUILD_LOCK:
            ix = cl.__dict__.get("_route_index")
            if ix is None:
                ix = cls(cl)
                cl.__dict__["_route_index"] = ix  # a frozen dataclass: cached like a cached_property
        return ix  # type: ignore[no-any-return]

    def shortest(self, cl: CenterlineGraph, need: float) -> tuple[dict, dict]:
        """All-pairs shortest paths over branches whose radius stays >= need (cached per need)."""
        key = round(need, 6)
        with self._lock:
            hit = self._apsp.get(key)
            if hit is None:
                g = nx.Graph()
                g.add_nodes_from(cl.graph.nodes)
                for e, (u, v, k) in enumerate(self.edges):
                    d = cl.graph.edges[u, v, k]
                    if u == v or d["min_radius_mm"] < need:
                        continue
                    if not g.has_edge(u, v) or g[u][v]["weight"] > d["length_mm"]:
                        g.add_edge(u, v, weight=d["length_mm"], e=e)
                dist, paths = {}, {}
                for n, (dd, pp) in nx.all_pairs_dijkstra(g, weight="weight"):
                    dist[n], paths[n] = dd, pp
                hit = (dist, {"paths": paths, "graph": g})
                self._apsp[key] = hit
        return hit


_BUILD_LOCK = threading.Lock()


def _segment_clear(cl: CenterlineGraph, a: FloatArray, b: FloatArray, clearance: float, step: float) -> bool:
    n = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = a + s * (b - a)
    # The SDF grid is exact within three voxels of the wall and a half-voxel-conservative EDT beyond.
    d = cl.geometry.sdf(pts)
    # A robot resting on a wall starts (or ends) with less clearance than a move needs: the
    # segment may not get closer to the wall than its own ends already are.
    need = min(clearance, float(d[0]) - 1e-6, float(d[-1]) - 1e-6) if clearance > 0 else clearance
    return bool(np.all(d >= need))


def _inside(cl: CenterlineGraph, p: FloatArray) -> bool:
    """Whether a point lies inside the lumen: the voxel SDF, or where it says no, the mesh itself.

    A tip thinner than a voxel is outside the voxel mask although inside the surface; the exact
    containment test (a ray through the mesh) decides there.
    """
    if float(cl.geometry.sdf(p[None])[0]) > 0:
        return True
    return bool(cl.geometry.lumen.mesh.contains(np.asarray(p, float)[None])[0])


def snap_to_centerline(cl: CenterlineGraph, name: str, p: FloatArray, ix: RouteIndex) -> tuple[int, int, FloatArray]:
    """Edge index and point index of the nearest visible centerline point."""
    if not _inside(cl, p):
        raise PointOutsideLumenError(name, p.tolist(), float(cl.geometry.wall_distance(p[None])[0]))
    k = min(16, ix.tree.n)
    dist, cand = ix.tree.query(p, k=k)
    for c in np.atleast_1d(cand):
        q = ix.tree.data[c]
        if _segment_clear(cl, p, q, 0.0, 0.2):
            return int(ix.edge_of[c]), int(ix.pos_of[c]), q
    c = int(np.atleast_1d(cand)[0])
    return int(ix.edge_of[c]), int(ix.pos_of[c]), ix.tree.data[c]


# An end whose join to the centerline leaves the path at more than this angle, by more than
# this share of the lumen's radius there, joins it farther on instead.
STEEP_JOIN_DEG = 45.0
STEEP_JOIN_SHARE = 0.25


def _gentle_join(
    cl: CenterlineGraph, end: FloatArray, cpts: FloatArray, crad: FloatArray, need: float, step: float
) -> tuple[FloatArray, FloatArray]:
    """The centerline path ``cpts`` (n, 3) mm from the snap point of ``end`` on, joined gently.

    An end off the centerline (a robot resting on the floor of a wide vessel, several mm below
    the axis) joins its nearest centerline point across the lumen. A robot on the wall cannot
    follow that segment: it runs along the wall's normal, the route's progress stands still in
    the wall's plane, and the policy asks for no motion. Such a steep join (more than
    ``STEEP_JOIN_DEG`` from the path, longer than ``STEEP_JOIN_SHARE`` of the radius) goes to
    the path point about twice its length farther on instead (a climb of about 27 degrees), or
    the nearest one before it that a straight segment reaches with the route's clearance; the
    points skipped are dropped. Other ends, and ends no segment reaches, are kept as they are.
    """
    off = cpts[0] - end
    d = float(np.linalg.norm(off))
    seg = np.linalg.norm(np.diff(cpts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if d <= STEEP_JOIN_SHARE * float(crad[0]) or arc[-1] <= 0:
        return cpts, crad
    k = int(np.searchsorted(arc, min(0.5 * arc[-1], float(crad[0])), side="right"))
    tangent = cpts[min(max(k, 1), len(cpts) - 1)] - cpts[0]
    nt = float(np.linalg.norm(tangent))
    if nt <= 0 or abs(float(off @ tangent)) / (d * nt) >= np.cos(np.radians(STEEP_JOIN_DEG)):
        return cpts, crad
    j = int(np.searchsorted(arc, min(2.0 * d, 0.5 * arc[-1]), side="right")) - 1
    while j > 0 and not _segment_clear(cl, end, cpts[j], need, step):
        j -= 1
    return cpts[j:], crad[j:]


# Spheres about a junction's node, as multiples of its inscribed radius, tried for the way
# through it from the widest down (see :func:`_cut_junctions`).
JUNCTION_CUT_SCALES = (2.0, 1.5, 1.0)


def _cut_junctions(
    cl: CenterlineGraph, cpts: FloatArray, crad: FloatArray, need: float, step: float
) -> tuple[FloatArray, FloatArray]:
    """The centerline path ``cpts`` (n, 3) mm with its way through each junction made straight.

    The branches' polylines meet at the junction's node, the centre of its inscribed sphere,
    which lies off the axis of a branch that leaves at an angle: a path from one branch to
    another dips to the node and back (branch-v1: 2.6 mm across the trunk, and a turn of more
    than 90 degrees where the lumen turns by 30), and a path straight on past a side branch
    bulges toward it. The points within a sphere about the node are replaced by the chord
    between the last point before it and the first after, where that chord keeps the route's
    clearance ``need`` (checked every ``step`` mm). Spheres of ``JUNCTION_CUT_SCALES`` times
    the node's radius are tried from the widest: the wider, the nearer the chord runs to the
    branches' own axes; at a right-angle turn in a narrow maze every chord would cut the corner
    and the path is kept. The chord's radius is interpolated from its ends (the junction is wider).
    """
    g = cl.graph
    keep = np.ones(len(cpts), bool)
    for _, d in g.nodes(data=True):
        if d.get("kind") != "junction":
            continue
        c = np.asarray(d["position_mm"], float)
        dist = np.linalg.norm(cpts - c, axis=1)
        for scale in JUNCTION_CUT_SCALES:
            idx = np.flatnonzero(dist < scale * float(d["radius_mm"]))
            cut = False
            for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1) if len(idx) else []:
                i0, i1 = int(run[0]), int(run[-1])
                if i0 == 0 or i1 == len(cpts) - 1:
                    continue  # the path starts or ends in the junction: nothing to pass through
                if _segment_clear(cl, cpts[i0 - 1], cpts[i1 + 1], need, step):
                    keep[i0 : i1 + 1] = False
                    cut = True
            if cut:
                break
    return cpts[keep], crad[keep]


def _resample(points: FloatArray, values: FloatArray, spacing: float) -> tuple[FloatArray, FloatArray]:
    """Resample a polyline (n, 3) and a per-point value (n,) at even arc-length spacing."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points, values = points[keep], values[keep]
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if len(points) < 2 or s[-1] <= 0:
        return points[:1].repeat(2, axis=0), values[:1].repeat(2)
    n = max(2, int(np.ceil(s[-1] / spacing)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, points[:, k]) for k in range(3)]), np.interp(t, s, values)


def _stray(points: FloatArray, a: FloatArray, b: FloatArray) -> float:
    """Largest distance of ``points`` (n, 3) from the segment ``a -> b``, mm."""
    ab = b - a
    L2 = float(ab @ ab)
    t = np.clip((points - a) @ ab / L2, 0.0, 1.0) if L2 > 1e-12 else np.zeros(len(points))
    q = a + t[:, None] * ab
    return float(np.sqrt(np.max(np.einsum("ij,ij->i", points - q, points - q))))


def _fit_line(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Least-squares line through ``points`` (n, 3): (a point on it, unit direction)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    d = vt[0]
    if float(d @ (points[-1] - points[0])) < 0:
        d = -d
    return c, d


def _line_distance(p: FloatArray, c: FloatArray, d: FloatArray) -> float:
    """Distance of ``p`` from the line through ``c`` along unit ``d``, mm."""
    e = p - c
    return float(np.linalg.norm(e - float(e @ d) * d))


def _inner(points: FloatArray, i: int, j: int, trim_mm: float) -> FloatArray:
    """Polyline points ``i..j`` without the first and last ``trim_mm`` (where the neighbouring bends begin)."""
    run = points[i : j + 1]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(run, axis=0), axis=1))])
    keep = (s >= trim_mm) & (s <= s[-1] - trim_mm)
    return run[keep] if int(keep.sum()) >= 3 else run


def _line_crossing(c1: FloatArray, d1: FloatArray, c2: FloatArray, d2: FloatArray) -> tuple[FloatArray, float] | None:
    """Where two lines cross (midpoint of their closest points) and their gap, mm; None if parallel."""
    w = c1 - c2
    b = float(d1 @ d2)
    den = 1.0 - b * b
    if den < 1e-6:
        return None
    t1 = (b * float(d2 @ w) - float(d1 @ w)) / den
    t2 = (float(d2 @ w) - b * float(d1 @ w)) / den
    p1, p2 = c1 + t1 * d1, c2 + t2 * d2
    return 0.5 * (p1 + p2), float(np.linalg.norm(p1 - p2))


def straight_moves(
    cl: CenterlineGraph, points: FloatArray, clearance_mm: float, step_mm: float, tolerance_mm: float = 0.25
) -> FloatArray:
    """Decomposition of a route polyline into straight moves down the middle of the lumen.

    Two passes:

    1. Greedy: from each waypoint the farthest later polyline point reached by a straight move
       that keeps ``clearance_mm`` to the wall *and* strays at most ``tolerance_mm`` from the
       polyline (doubling, then bisection). A move from wall to wall across a corridor would
       be shorter in count but puts the robot on the inside of every corner.
    2. Corners (:func:`_corners`): where a bend of the polyline became short moves between two
       long ones (a long move is at least one lumen diameter), the short ones are replaced by
       the point where the two long runs' centre lines cross, when that keeps the clearance;
       runs on one line are joined (a junction's detour), and a short first or last move (an
       off-centre start or goal) joins its neighbour. A maze's corridors then meet at the
       middle of each corner, the way a person steers it.

    The centred moves are taken when they are no more than the plain greedy ones (any stray,
    clearance only: wall to wall); otherwise those.

    Parameters
    ----------
    points : (n, 3) float, mm, twin frame
        The route polyline (centerline points between the ends).
    clearance_mm : float
        Robot radius plus margin, mm.

    Returns
    -------
    (m, 3) float, mm: the moves' end points, the route's start first and its end last.
    """
    if len(points) < 2:
        return points.copy()
    centred = _corners(
        cl, points, _greedy(cl, points, clearance_mm, step_mm, tolerance_mm), clearance_mm, step_mm, tolerance_mm
    )
    wide = points[_greedy(cl, points, clearance_mm, step_mm, math.inf)]
    # Down the middle only where that costs no extra move (a curved vessel or a narrow maze's
    # rippled centerline would be cut into many short moves): else the wall-to-wall moves.
    return centred if len(centred) <= len(wide) else wide


def _greedy(
    cl: CenterlineGraph, points: FloatArray, clearance_mm: float, step_mm: float, tolerance_mm: float
) -> list[int]:
    """Pass 1 of :func:`straight_moves`: indices of the greedy moves' end points (``tolerance_mm`` inf: any stray)."""
    n = len(points)

    def ok(i: int, j: int) -> bool:
        if math.isfinite(tolerance_mm) and _stray(points[i : j + 1], points[i], points[j]) > tolerance_mm:
            return False
        return _segment_clear(cl, points[i], points[j], clearance_mm, step_mm)

    out = [0]
    i = 0
    while i < n - 1:
        lo, step = i + 1, 8
        hi = None
        while True:  # doubling: find an unreachable index beyond the reachable one
            j = min(i + step, n - 1)
            if ok(i, j):
                lo = j
                if j == n - 1:
                    break
                step *= 2
            else:
                hi = j
                break
        if hi is not None:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if ok(i, mid):
                    lo = mid
                else:
                    hi = mid
        i = lo
        out.append(i)
    return out


def _corners(
    cl: CenterlineGraph, points: FloatArray, idx: list[int], clearance_mm: float, step_mm: float, tol: float
) -> FloatArray:
    """Pass 2 of :func:`straight_moves`: the vertices between two long moves, simplified.

    A long move is at least a lumen diameter. Between two long runs that go on in the same
    direction (within 10 degrees) the vertices are dropped when the runs lie on one line, each
    run's centre within 2 ``tol`` of the other's centre line (the centerline's detour toward a
    side branch at a junction is not a bend); between runs that turn by 30 degrees or more they
    become the one point where the runs' centre lines cross (the middle of a corner). A short first or last move (an
    off-centre start or goal) joins its long neighbour. Every new move keeps the clearance.
    """
    V = [points[k].copy() for k in idx]
    radius = cl.geometry.wall_distance(points[idx], rel_tol=0.02)
    m = len(idx) - 1
    long_ = []
    for k in range(m):
        r = max(float(radius[k]), float(radius[k + 1]), clearance_mm)
        long_.append(float(np.linalg.norm(points[idx[k + 1]] - points[idx[k]])) >= 2.0 * r)
    keep = [True] * len(V)
    cos_straight, cos_corner = math.cos(math.radians(10.0)), math.cos(math.radians(30.0))
    ka = next((k for k in range(m) if long_[k]), None)
    while ka is not None:
        kb = next((k for k in range(ka + 1, m) if long_[k]), None)
        if kb is None:
            break
        a = next(V[k] for k in range(ka, -1, -1) if keep[k])  # where move ka starts now
        end = V[kb + 1]
        c1, d1 = _fit_line(_inner(points, idx[ka], idx[ka + 1], float(max(radius[ka], radius[ka + 1]))))
        c2, d2 = _fit_line(_inner(points, idx[kb], idx[kb + 1], float(max(radius[kb], radius[kb + 1]))))
        cos = float(d1 @ d2)
        if cos >= cos_straight:
            # One line through both runs: each run's centre within 2 tol of the other's line
            # (the ends may still lie in the next bends, which the next step moves to its corner).
            gap = max(_line_distance(c2, c1, d1), _line_distance(c1, c2, d2))
            if gap <= 2.0 * tol and _segment_clear(cl, a, end, clearance_mm, step_mm):
                for k in range(ka + 1, kb + 1):
                    keep[k] = False
        elif cos <= cos_corner:
            hit = _line_crossing(c1, d1, c2, d2)
            if hit is not None and hit[1] <= tol:
                x = hit[0]
                bend = points[idx[ka + 1] : idx[kb] + 1]
                near = float(np.min(np.linalg.norm(bend - x, axis=1)))
                r_bend = float(np.max(radius[ka + 1 : kb + 1]))
                if (
                    near <= r_bend
                    and _segment_clear(cl, a, x, clearance_mm, step_mm)
                    and _segment_clear(cl, x, end, clearance_mm, step_mm)
                ):
                    V[ka + 1] = x
                    keep[ka + 1] = True
                    for k in range(ka + 2, kb + 1):
                        keep[k] = False
        ka = kb
    # The route's own ends (an off-centre start or goal joined to the centerline) make a
    # short first or last move: one straight move from the end to the far end of its long
    # neighbour, when that strays from the neighbour's run by no more than tol plus the end's offset.
    for short, nb, drop in ((0, 1, 1), (m - 1, m - 2, m - 1)):
        if m < 2 or long_[short] or not long_[nb] or not keep[drop]:
            continue
        run = _inner(points, idx[nb], idx[nb + 1], float(max(radius[nb], radius[nb + 1])))
        # The far end of the neighbour as it is now (a vertex past a junction may be gone).
        if short == 0:
            a, b = V[0], next(V[k] for k in range(drop + 1, len(V)) if keep[k])
        else:
            a, b = next(V[k] for k in range(drop - 1, -1, -1) if keep[k]), V[-1]
        # A move from an off-centre end converges on the centre line: it may stray by the end's own offset.
        offset = float(np.linalg.norm(V[drop] - (V[0] if short == 0 else V[-1])))
        if _stray(run, a, b) <= tol + offset and _segment_clear(cl, a, b, clearance_mm, step_mm):
            keep[drop] = False
    return np.array([v for v, k in zip(V, keep, strict=True) if k])


def best_path(
    cl: CenterlineGraph, ix: RouteIndex, snap_s: tuple[int, int], snap_g: tuple[int, int], need: float
) -> tuple[FloatArray, FloatArray] | None:
    """Shortest centerline polyline (points, radius) between two snap points, or None."""
    g = cl.graph
    (es, ps), (eg, pg) = snap_s, snap_g
    us, vs, ks = ix.edges[es]
    ug, vg, kg = ix.edges[eg]
    Ps, Rs = g.edges[us, vs, ks]["points_mm"], g.edges[us, vs, ks]["radius_mm"]
    Pg, Rg = g.edges[ug, vg, kg]["points_mm"], g.edges[ug, vg, kg]["radius_mm"]

    def length(p: FloatArray) -> float:
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0

    options: list[tuple[float, FloatArray, FloatArray]] = []
    if es == eg:
        lo, hi = sorted((ps, pg))
        seg_p, seg_r = Ps[lo : hi + 1], Rs[lo : hi + 1]
        if seg_r.min() >= need:
            if ps > pg:
                seg_p, seg_r = seg_p[::-1], seg_r[::-1]
            options.append((length(seg_p), seg_p, seg_r))
    # Start leg to either end of its branch, goal leg from either end of its branch.
    legs_s = [(us, Ps[ps::-1], Rs[ps::-1]), (vs, Ps[ps:], Rs[ps:])]
    legs_g = [(ug, Pg[: pg + 1], Rg[: pg + 1]), (vg, Pg[pg:][::-1], Rg[pg:][::-1])]
    dist, extra = ix.shortest(cl, need)
    paths, sg = extra["paths"], extra["graph"]
    for a, pa, ra in legs_s:
        if ra.min() < need:
            continue
        for b, pb, rb in legs_g:
            if rb.min() < need or b not in dist.get(a, {}):
                continue
            options.append((length(pa) + dist[a][b] + length(pb), (a, pa, ra), (b, pb, rb)))  # type: ignore[arg-type]
    if not options:
        return None
    best = min(options, key=lambda o: o[0])
    if isinstance(best[1], np.ndarray):
        return best[1], best[2]  # type: ignore[return-value]
    (a, pa, ra), (b, pb, rb) = best[1], best[2]  # type: ignore[misc]
    pts, rad = [pa], [ra]
    node_path = paths[a][b]
    for x, y in zip(node_path[:-1], node_path[1:], strict=True):
        u, v, k = ix.edges[sg[x][y]["e"]]
        P, R = g.edges[u, v, k]["points_mm"], g.edges[u, v, k]["radius_mm"]
        if u != x:
            P, R = P[::-1], R[::-1]
        pts.append(P[1:])
        rad.append(R[1:])
    pts.append(pb[1:])
    rad.append(rb[1:])
    return np.vstack(pts), np.concatenate(rad)


def plan_route(
    cl: CenterlineGraph,
    start_mm: FloatArray,
    goal_mm: FloatArray,
    robot: HasRadius | float,
    settings: RouteSettings | None = None,
    index: RouteIndex | None = None,
) -> Route:
    """Plan the shortest feasible route from ``start_mm`` to ``goal_mm``.

    Parameters
    ----------
    cl : CenterlineGraph
        Centerline graph of the lumen (with its geometry).
    start_mm, goal_mm : (3,) float
        Points inside the lumen, mm, twin frame.
    robot : object with ``radius_mm``, or float
        The robot (or its radius, mm).
    settings : RouteSettings, optional
    index : RouteIndex, optional
        The graph's index (:meth:`RouteIndex.of` when omitted).

    Raises
    ------
    PointOutsideLumenError
        Start or goal outside the lumen (with the distance to the wall).
    NoRouteError
        Start and goal in lumens that are not connected.
    InfeasibleRouteError
        The robot does not fit; names the narrowest place, its radius and the robot size.
    """
    s = settings or RouteSettings()
    r_robot = float(robot) if isinstance(robot, (int, float)) else float(robot.radius_mm)
    need = r_robot + s.margin_mm
    start = np.asarray(start_mm, float)
    goal = np.asarray(goal_mm, float)
    if cl.graph.number_of_edges() == 0:
        # A blob (a chamber, an aneurysm on its own) whose medial axis is a point: the route is
        # the straight segment, when the robot fits along it.
        for name, p in (("start", start), ("goal", goal)):
            if not _inside(cl, p):
                raise PointOutsideLumenError(name, p.tolist(), float(cl.geometry.wall_distance(p[None])[0]))
        if not _segment_clear(cl, start, goal, need, s.check_step_mm):
            raise NoRouteError(
                "the lumen has no branches (its medial axis is a point) and the straight segment from "
                f"start to goal does not keep {need:.2f} mm from the wall"
            )
        best: tuple[FloatArray, FloatArray] | None = (np.zeros((0, 3)), np.zeros(0))
    else:
        ix = index if index is not None else RouteIndex.of(cl)
        es, ps, qs = snap_to_centerline(cl, "start", start, ix)
        eg, pg, qg = snap_to_centerline(cl, "goal", goal, ix)
        best = best_path(cl, ix, (es, ps), (eg, pg), need)
    if best is None:
        free = best_path(cl, ix, (es, ps), (eg, pg), 0.0)
        if free is None:
            raise NoRouteError("start and goal lie in lumens that are not connected")
        pts, rad = free
        i = int(np.argmin(rad))
        err = InfeasibleRouteError(pts[i], float(rad[i]), r_robot, need)
        first = int(np.argmax(rad < need))
        err.blocked_at_mm = tuple(float(x) for x in pts[first])  # type: ignore[attr-defined]
        raise err
    cpts, crad = best
    if len(cpts) >= 3:
        cpts, crad = _cut_junctions(cl, cpts, crad, need, s.check_step_mm)
    # The ends: the actual start/goal joined to the centerline (radius: wall clearance there),
    # gently where they lie off it (see :func:`_gentle_join`).
    if len(cpts) >= 2:
        cpts, crad = _gentle_join(cl, start, cpts, crad, need, s.check_step_mm)
        rp, rr = _gentle_join(cl, goal, cpts[::-1], crad[::-1], need, s.check_step_mm)
        cpts, crad = rp[::-1], rr[::-1]
    full = np.vstack([start[None], cpts, goal[None]])
    ends_r = cl.geometry.wall_distance(np.array([start, goal]), rel_tol=0.02)
    pts, radius = _resample(full, np.concatenate([[ends_r[0]], crad, [ends_r[1]]]), s.spacing_mm)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    tan = np.gradient(pts, arc, axis=0) if len(pts) > 2 else np.repeat((pts[-1] - pts[0])[None], len(pts), 0)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    curv = np.linalg.norm(np.gradient(tan, arc, axis=0), axis=1) if len(pts) > 2 else np.zeros(len(pts))
    moves = straight_moves(cl, pts, need, s.check_step_mm, s.move_tolerance_mm)
    return Route(
        points_mm=pts,
        radius_mm=radius,
        arc_length_mm=arc,
        tangent=tan,
        curvature_per_mm=curv,
        moves_mm=moves,
        robot_radius_mm=r_robot,
        margin_mm=s.margin_mm,
    )
