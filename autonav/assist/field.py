"""The centerline as the assist sees it: samples, the way to each goal, the lumen's width, gates.

Built once per world and goal set (:func:`build_assist_map`), read-only afterwards:

- **samples** of every branch polyline, joined into one graph (junction nodes included);
- for each candidate goal, the **next hop** from every sample along the shortest centerline
  path to it (one Dijkstra per goal), so the direction toward a goal from any point is a
  lookup and a short walk (the Q-function of the Boltzmann operator model);
- the lumen's **lateral half-widths** at each sample, in the plane across the centerline that
  contains the horizontal (a flat phantom's in-plane width, not its depth);
- **gates** at the entrance of forbidden branches (marked by the user, or too narrow for the
  robot): a plane just past the junction's inscribed sphere that the fixtures keep the robot behind.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from autonav.errors import SettingsError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Candidate:
    """A place the operator may be heading for: a named goal or a branch end.

    Attributes
    ----------
    name : str
        The goal's name, or ``end N`` for branch end node N (as the twin labels it).
    position_mm : (3,) float
        Twin frame, mm.
    node : int or None
        The centerline graph's end node it lies at (None for a goal away from any end).
    """

    name: str
    position_mm: FloatArray
    node: int | None = None


@dataclass(frozen=True)
class Gate:
    """The entrance of a forbidden branch: the fixtures keep the robot on the junction's side.

    Attributes
    ----------
    name : str
        What is behind it (a candidate's name).
    why : str
        "forbidden" (marked by the user) or "too narrow (r = ... mm)".
    point_mm : (3,) float
        A point of the gate plane, mm.
    normal : (3,) float
        Unit normal pointing into the forbidden branch.
    samples : (k,) int
        The samples behind the gate (the forbidden region).
    radius_mm : float
        The branch's lumen radius at the gate, mm (its doorway).
    """

    name: str
    why: str
    point_mm: FloatArray
    normal: FloatArray
    samples: IntArray
    radius_mm: float = 0.0


@dataclass(frozen=True)
class AssistMap:
    """Read-only centerline data for goal inference and fixtures (see module docstring).

    Attributes
    ----------
    points_mm : (n, 3) float
        Samples, mm, twin frame.
    radius_mm : (n,) float
        Inscribed lumen radius at each sample, mm.
    tangent : (n, 3) float
        Unit direction of the branch at each sample.
    lateral : (n, 3) float
        Unit lateral direction (across the branch, horizontal where possible).
    half_width_mm : (n, 2) float
        Distance from the sample to the wall along +lateral and -lateral, mm.
    candidates : tuple of Candidate
    next_hop : (n_candidates, n) int
        Next sample toward each candidate (-9999 at the candidate's own sample).
    cost_mm : (n_candidates, n) float
        Centerline distance to each candidate, mm (inf where unreachable).
    gates : tuple of Gate
    forbidden : (n,) bool
        Samples behind any gate.
    gate_index : (n,) int
        Index into ``gates`` of the gate each sample is behind (-1: none).
    """

    points_mm: FloatArray
    radius_mm: FloatArray
    tangent: FloatArray
    lateral: FloatArray
    half_width_mm: FloatArray
    candidates: tuple[Candidate, ...]
    next_hop: IntArray
    cost_mm: FloatArray
    gates: tuple[Gate, ...]
    forbidden: NDArray[np.bool_]
    gate_index: IntArray
    tree: cKDTree = field(repr=False)

    def nearest(self, p_mm: FloatArray) -> int:
        """Index of the sample nearest ``p_mm``."""
        return int(self.tree.query(np.asarray(p_mm, float))[1])

    def direction(self, k: int, p_mm: FloatArray, lookahead_mm: float) -> FloatArray:
        """Unit direction from ``p_mm`` toward candidate ``k`` along the centerline (a point ``lookahead_mm`` ahead).

        Zero where the candidate cannot be reached along the centerline.
        """
        p = np.asarray(p_mm, float)
        i = self.nearest(p)
        if not np.isfinite(self.cost_mm[k, i]):
            return np.zeros(3)
        hop = self.next_hop[k]
        walked = 0.0
        while walked < lookahead_mm:
            j = int(hop[i])
            if j < 0:  # the candidate's own sample
                break
            walked += float(np.linalg.norm(self.points_mm[j] - self.points_mm[i]))
            i = j
        target = self.points_mm[i] if walked >= lookahead_mm else self.candidates[k].position_mm
        d = target - p
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-9 else np.zeros(3)

    def behind_gate(self, p_mm: FloatArray) -> Gate | None:
        """The gate ``p_mm`` has passed (its centre beyond the gate's plane, in that branch), or None.

        The nearest sample alone is not enough: on the floor in front of a gate, a sample
        behind it can be nearer in 3-D than any in front.
        """
        p = np.asarray(p_mm, float)
        g = self.gate_of(self.nearest(p))
        if g is None or float((p - g.point_mm) @ g.normal) <= 0.0:
            return None
        return g

    def gate_of(self, i: int) -> Gate | None:
        """The gate whose forbidden region holds sample ``i`` (None outside every one)."""
        k = int(self.gate_index[i])
        return self.gates[k] if k >= 0 else None


def _march(sdf: object, p: FloatArray, u: FloatArray, limit_mm: float, min_step: float) -> float:
    """Distance from ``p`` along ``u`` to where the signed distance field turns negative, mm."""
    s = 0.0
    step = 0.0
    q = p.copy()
    d = float(sdf(q[None])[0])  # type: ignore[operator]
    while d > 0 and s < limit_mm:
        step = max(d, min_step)
        s += step
        q = p + s * u
        d = float(sdf(q[None])[0])  # type: ignore[operator]
    if d <= 0 < step and s < limit_mm:
        # The last step (at least min_step) crossed the wall: bisect it, or the width reads up
        # to min_step too wide and the wall fixture lets the robot that much nearer the wall.
        lo, hi = s - step, s
        for _ in range(10):
            mid = 0.5 * (lo + hi)
            if float(sdf((p + mid * u)[None])[0]) > 0:  # type: ignore[operator]
                lo = mid
            else:
                hi = mid
        s = 0.5 * (lo + hi)
    return min(s, limit_mm)


def build_assist_map(
    centerline: object,
    goals: list[tuple[str, FloatArray]],
    robot_radius_mm: float,
    forbid: tuple[str, ...] = (),
    margin_mm: float = 0.1,
    spacing_mm: float | None = None,
    gate_narrow: bool = True,
) -> AssistMap:
    """The assist's map of ``centerline`` (a :class:`~autonav.planning.centerline.CenterlineGraph`).

    Parameters
    ----------
    goals : list of (name, (3,) mm)
        The world's named goals; branch ends away from every goal are added as ``end N``.
    robot_radius_mm : float
        Branches narrower than this plus ``margin_mm`` are closed by a gate.
    forbid : tuple of str
        Candidate names (goals or ``end N``) whose branches are closed by a gate.
    spacing_mm : float or None
        Resampling step (default: half the pitch-free median radius, 0.25 to 1 mm).
    gate_narrow : bool
        Close branches too narrow for the robot (False: a map of the anatomy as a person
        knows it, every branch open, for a simulated operator).
    """
    g = centerline.graph  # type: ignore[attr-defined]
    geo = centerline.geometry  # type: ignore[attr-defined]
    radii_all = (
        np.concatenate([d["radius_mm"] for _, _, d in g.edges(data=True)]) if g.number_of_edges() else np.ones(1)
    )
    step = float(spacing_mm) if spacing_mm else float(np.clip(0.5 * np.median(radii_all), 0.25, 1.0))
    pts: list[FloatArray] = []
    rad: list[FloatArray] = []
    edge_of: list[int] = []
    node_index: dict[int, int] = {}
    rows: list[int] = []
    cols: list[int] = []
    w: list[float] = []
    n = 0
    for n_id, d in g.nodes(data=True):  # junction and end nodes first: one sample each
        node_index[n_id] = n
        pts.append(np.asarray(d["position_mm"], float)[None])
        rad.append(np.array([float(d["radius_mm"])]))
        edge_of.append(-1)
        n += 1
    edges = list(g.edges(keys=True, data=True))
    edge_samples: list[IntArray] = []
    for e, (u, v, _k, d) in enumerate(edges):
        p = np.asarray(d["points_mm"], float)
        r = np.asarray(d["radius_mm"], float)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        m = max(2, int(math.ceil(s[-1] / step)) + 1)
        si = np.linspace(0.0, s[-1], m)[1:-1]  # the ends are the nodes' samples
        q = np.column_stack([np.interp(si, s, p[:, c]) for c in range(3)]) if len(si) else np.zeros((0, 3))
        rq = np.interp(si, s, r) if len(si) else np.zeros(0)
        idx = np.arange(n, n + len(q))
        chain = np.r_[node_index[u], idx, node_index[v]].astype(np.int64)
        edge_samples.append(chain)
        pts.append(q)
        rad.append(rq)
        edge_of.extend([e] * len(q))
        n += len(q)
    P = np.vstack(pts)
    R = np.concatenate(rad)
    for chain in edge_samples:
        dist = np.linalg.norm(P[chain[1:]] - P[chain[:-1]], axis=1)
        rows.extend(chain[:-1].tolist())
        cols.extend(chain[1:].tolist())
        w.extend(np.maximum(dist, 1e-6).tolist())
    A = csr_matrix((w + w, (rows + cols, cols + rows)), shape=(n, n))
    # Tangents from neighbours along each chain; lateral: horizontal and across the tangent.
    T = np.zeros_like(P)
    for chain in edge_samples:
        d = np.gradient(P[chain], axis=0) if len(chain) > 1 else np.zeros((1, 3))
        T[chain] += d
    T /= np.maximum(np.linalg.norm(T, axis=1, keepdims=True), 1e-12)
    up = np.array([0.0, 0.0, 1.0])
    L = np.cross(up, T)
    bad = np.linalg.norm(L, axis=1) < 1e-6  # a vertical branch: any horizontal direction
    L[bad] = np.array([1.0, 0.0, 0.0])
    L /= np.linalg.norm(L, axis=1, keepdims=True)
    limit = 4.0 * float(R.max()) + 5.0
    min_step = 0.25 * float(centerline.pitch_mm)  # type: ignore[attr-defined]
    HW = np.array(
        [
            [_march(geo.sdf, P[i], L[i], limit, min_step), _march(geo.sdf, P[i], -L[i], limit, min_step)]
            for i in range(n)
        ]
    )
    # Candidates: the goals, then the branch ends not at a goal.
    tree = cKDTree(P)
    cands: list[Candidate] = []
    for name, pos in goals:
        p = np.asarray(pos, float)
        node = None
        best = math.inf
        for e in g.nodes:
            if g.nodes[e]["kind"] != "end":
                continue
            dist = float(np.linalg.norm(np.asarray(g.nodes[e]["position_mm"], float) - p))
            # A goal sits a little inside its branch's end: within a few radii it is that end.
            if dist < max(4.0 * float(g.nodes[e]["radius_mm"]), 6.0) and dist < best:
                node, best = e, dist
        cands.append(Candidate(name, p, node))
    taken = {c.node for c in cands}
    for e in g.nodes:
        if g.nodes[e]["kind"] == "end" and e not in taken:
            cands.append(Candidate(f"end {e}", np.asarray(g.nodes[e]["position_mm"], float), e))
    names = [c.name for c in cands]
    unknown = [f for f in forbid if f not in names]
    if unknown:
        raise SettingsError(
            f"--forbid: no goal or branch end named {', '.join(map(repr, unknown))} (have: {', '.join(names)})"
        )
    # Gates: forbidden by the user, or a terminal branch too narrow for the robot.
    gates: list[Gate] = []
    forbidden = np.zeros(n, bool)
    gate_index = np.full(n, -1, np.int64)
    for c in cands:
        if c.node is None:
            continue
        inc = [(e, edges[e]) for e in range(len(edges)) if c.node in (edges[e][0], edges[e][1])]
        if len(inc) != 1:
            continue
        e, (u, v, _k, d) = inc[0]
        chain = edge_samples[e] if v == c.node else edge_samples[e][::-1]  # from the junction to the end
        # Too narrow only if it narrows before the candidate: a cone's tip beyond its goal is
        # no reason to close the way to the goal.
        upto = int(np.argmin(np.linalg.norm(P[chain] - c.position_mm, axis=1)))
        r_min = float(np.min(R[chain[: upto + 1]]))
        narrow = gate_narrow and r_min < robot_radius_mm + margin_mm
        if c.name not in forbid and not narrow:
            continue
        J = chain[0]
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(P[chain], axis=0), axis=1))]
        s_gate = float(R[J]) + robot_radius_mm + margin_mm
        k = int(np.searchsorted(s, s_gate))
        k = min(max(k, 1), len(chain) - 1)
        # The branch's heading over two junction radii past the gate: inside the junction's overlap
        # zone the medial axis still curves, and the next sample's tangent can be 30 degrees off.
        k2 = min(max(int(np.searchsorted(s, s[k] + 2.0 * float(R[J]))), k + 1), len(chain) - 1)
        normal = P[chain[k2]] - P[chain[k - 1]]
        normal /= max(float(np.linalg.norm(normal)), 1e-12)
        behind = chain[k:]
        forbidden[behind] = True
        gate_index[behind] = len(gates)
        why = "forbidden" if c.name in forbid else f"too narrow (r = {r_min:.2f} mm)"
        gates.append(Gate(c.name, why, P[chain[k]].copy(), normal, np.asarray(behind, np.int64), float(R[chain[k]])))
    closed = {gt.name for gt in gates}
    open_cands = [c for c in cands if c.name not in closed]
    if not open_cands:
        raise SettingsError("every goal and branch end is forbidden or too narrow: nothing to assist toward")
    hops = []
    costs = []
    for c in open_cands:
        src = int(tree.query(c.position_mm)[1])
        dist, pred = dijkstra(A, directed=False, indices=src, return_predecessors=True)
        hops.append(pred.astype(np.int64))
        costs.append(dist)
    hop_arr, cost_arr = np.array(hops), np.array(costs)
    for arr in (P, R, T, L, HW, forbidden, gate_index, hop_arr, cost_arr):
        arr.setflags(write=False)
    return AssistMap(P, R, T, L, HW, tuple(open_cands), hop_arr, cost_arr, tuple(gates), forbidden, gate_index, tree)
