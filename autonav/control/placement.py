"""Where the magnet rides relative to the robot: below it (the robot rolls on the floor) or above it.

The spinning magnet's cycle-averaged pull is attractive, and the robot is denser than the
fluid: with the magnet below, weight and pull press the robot on the lumen's floor, and at a
joint the floor leads into the lower branch. Where the route takes the upper branch of a joint
whose other branch falls away (a 3-D tree whose branches part along the vertical), no speed
or heading on the floor gets there. A magnet 150 mm above the robot pulls it up harder than
its weight (for the generated trees' 1 mm helix: 3.3e-5 N against 2.0e-5 N), so the robot
rides the ceiling, which leads into the upper branch. Straight above, the magnet would shadow
the robot in an antero-posterior X-ray; it is set ``side_mm`` to the side, across the route,
on the side where the route's branches part from their siblings sideways the most (the pull's
small sideways part then presses the robot towards its branch, not the other).

Found with truth perception on generated 3-D Murray trees (experiments/three_d_families.py,
seeds 9000+, which this was developed on): trees 0, 3 and 7 to END_1 stop 60-80 mm short with
the magnet below, and arrive with it 150 mm above and 30 mm to the side this module picks;
the other side fails on all three, and (tree 3) 30-50 mm ahead of or behind the robot, a load
tilted along the route, fails too. The choice between below and above (``auto``) is a rule of
thumb, not a proof: measured on another block of trees in the README.

The placement is chosen once per run from the planned route (:func:`choose_offset`): the
contact model, the lumen depth and the controllers all assume one load direction for a run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from autonav.planning.centerline import CenterlineGraph

FloatArray = NDArray[np.float64]

# A branch "rises above" its siblings when its direction's z (unit vectors, 3 joint radii out)
# exceeds theirs by this much (about 30 degrees of parting in the vertical).
RISE_MIN = 0.5


@dataclass(frozen=True)
class Placement:
    """The chosen magnet offset and why.

    Attributes
    ----------
    offset_mm : (3,) float, mm, twin frame
        The magnet's centre minus the robot's.
    above : bool
        The magnet rides above the robot.
    reason : str
        What decided it, in words.
    """

    offset_mm: tuple[float, float, float]
    above: bool
    reason: str


def _along(pts: FloatArray, s_mm: float) -> FloatArray:
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    c = np.concatenate([[0.0], np.cumsum(seg)])
    s = min(float(s_mm), float(c[-1]))
    return np.array([np.interp(s, c, pts[:, k]) for k in range(3)])


def route_joints(
    centerline: CenterlineGraph, route_mm: FloatArray
) -> list[tuple[FloatArray, FloatArray, FloatArray, list[FloatArray]]]:
    """The joints a route passes: (joint position, direction in, direction out, sibling directions).

    Directions are unit vectors from the joint to its branches' points three joint radii out
    (the incoming one reversed: the way the route travels); a joint is on the route when the
    route passes within two of its radii, a branch when that point lies within 1.5 radii of it.
    """
    g = centerline.graph
    route = np.asarray(route_mm, float)
    if len(route) < 2:
        return []
    seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    tree = cKDTree(route)
    out = []
    for n in g.nodes:
        if g.degree(n) < 3:
            continue
        p = np.asarray(g.nodes[n]["position_mm"], float)
        r = float(g.nodes[n]["radius_mm"])
        dj, ij = tree.query(p)
        if dj > 2.0 * r:  # a route smooths its way through a joint: it may pass up to a radius off its node
            continue
        d_in, d_out, sib = None, None, []
        for _u, _v, d in g.edges(n, data=True):
            pts = np.asarray(d["points_mm"], float)
            if np.linalg.norm(pts[0] - p) > np.linalg.norm(pts[-1] - p):
                pts = pts[::-1]
            q = _along(pts, 3.0 * r)
            v = q - p
            nv = float(np.linalg.norm(v))
            if nv <= 1e-9:
                continue
            v = v / nv
            dq, iq = tree.query(q)
            if dq < 1.5 * r and s[iq] < s[ij]:
                d_in = -v
            elif dq < 1.5 * r and d_out is None:
                d_out = v
            else:
                sib.append(v)
        if d_in is not None and d_out is not None and sib:
            out.append((p, d_in, d_out, sib))
    out.sort(key=lambda j: float(s[tree.query(j[0])[1]]))
    return out


def choose_offset(
    centerline: CenterlineGraph,
    route_mm: FloatArray,
    below_mm: tuple[float, float, float],
    lift_mm: float = 150.0,
    side_mm: float = 30.0,
    force_above: bool = False,
) -> Placement:
    """Below (``below_mm``, the default) unless the route takes a branch that rises above the other.

    Parameters
    ----------
    centerline : CenterlineGraph
    route_mm : (n, 3) float, mm, twin frame
        The planned route's points.
    below_mm : (3,) float, mm
        The default offset (the magnet below the robot).
    lift_mm, side_mm : float
        Height above the robot and sideways distance of the magnet when it rides above, mm.
    force_above : bool
        Above whatever the joints say (the side still from them).
    """
    joints = route_joints(centerline, route_mm)
    rising = [j for j in joints if float(j[2][2]) - max(float(v[2]) for v in j[3]) > RISE_MIN]
    falling = [j for j in joints if min(float(v[2]) for v in j[3]) - float(j[2][2]) > RISE_MIN]
    if not rising and not force_above:
        return Placement(below_mm, False, "no joint on the route where the route's branch rises above the others")
    # Sideways: across the route, towards where its branch parts from the others the most.
    best, side = 0.0, np.array([0.0, 1.0, 0.0])
    for _p, d_in, d_out, sib in joints:
        t = np.array([d_in[0], d_in[1], 0.0])
        if float(np.linalg.norm(t)) < 1e-6:
            continue
        t /= float(np.linalg.norm(t))
        n = np.array([-t[1], t[0], 0.0])
        for v in sib:
            lat = float((d_out - v) @ n)
            if abs(lat) > abs(best):
                best, side = lat, (n if lat > 0 else -n)
    off = side * side_mm + np.array([0.0, 0.0, lift_mm])
    return Placement(
        (float(off[0]), float(off[1]), float(off[2])),
        True,
        f"{'asked for; ' if force_above else ''}the route's branch rises above the other at {len(rising)} "
        f"joint(s) and falls below it at {len(falling)}: the magnet rides {lift_mm:g} mm above the robot "
        f"and {side_mm:g} mm to its side",
    )
