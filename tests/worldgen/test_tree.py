"""Generated trees: Murray's law, topology, routes and the largest robot, against the pieces."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.worldgen.build import SEGMENTS
from autonav.worldgen.tree import (
    GOAL_INSET_MM,
    ConesParams,
    MurrayParams,
    generate_cones,
    generate_murray,
    murray_residual,
)

TREES = [
    (generate_cones, ConesParams()),
    (generate_cones, ConesParams(n_cones=1, junction="sharp")),  # a trunk that narrows: no junction
    (generate_cones, ConesParams(n_cones=4, fan_deg=90.0, junction="sharp", trunk_length_mm=30.0, cone_length_mm=70.0)),
    (generate_cones, ConesParams(n_cones=3, fan_deg=40.0, junction="fillet", tip_diameters_mm=(0.5, 2.0, 4.0))),
    (generate_murray, MurrayParams(depth=2)),
    (generate_murray, MurrayParams(depth=3, asymmetry=0.5, three_d=True)),
    # Depth 4 with short segments: the thinnest tips are shorter than twice the inset.
    (generate_murray, MurrayParams(depth=4, asymmetry=0.5, length_per_radius=8.0, three_d=True)),
]


def _graph(pieces):
    g = nx.Graph()
    for pc in pieces:
        a, b = tuple(np.round(pc.start, 4)), tuple(np.round(pc.end, 4))
        g.add_edge(a, b, length=float(np.linalg.norm(np.subtract(pc.end, pc.start))), r=min(pc.r0, pc.r1), piece=pc)
    return g


@pytest.mark.parametrize(("gen", "params"), TREES)
def test_topology_routes_and_largest_robot_follow_the_pieces(gen, params):
    t = gen(params, seed=2)
    assert t.spec.lumen.is_watertight and t.spec.lumen.is_winding_consistent
    g = _graph(t.spec.pieces)
    assert nx.is_tree(g)
    assert t.truth.ends == sum(1 for n in g if g.degree(n) == 1)
    assert t.truth.junctions == sum(1 for n in g if g.degree(n) >= 3)
    root = tuple(np.round(t.spec.pieces[0].start, 4))
    for name, pos in t.spec.goals:
        # The goal lies GOAL_INSET_MM inside a tip: the path to the tip, less the inset.
        tip = min((n for n in g if g.degree(n) == 1 and n != root), key=lambda n: np.linalg.norm(np.subtract(n, pos)))
        path = nx.shortest_path(g, root, tip)
        # ... and from START, which lies on the root's axis GOAL_INSET_MM inside its open end
        # (half the branch when that is shorter: the goal must stay inside its own branch).
        start = np.asarray(t.spec.start[1])
        root_len = g[path[0]][path[1]]["length"]
        tip_len = g[path[-2]][path[-1]]["length"]
        assert np.linalg.norm(start - np.asarray(root)) == pytest.approx(min(GOAL_INSET_MM, root_len / 2), abs=1e-4)
        assert np.linalg.norm(np.asarray(pos) - np.asarray(tip)) == pytest.approx(
            min(GOAL_INSET_MM, tip_len / 2), abs=1e-4
        )
        length = (
            sum(g[a][b]["length"] for a, b in zip(path[:-1], path[1:], strict=True))
            - min(GOAL_INSET_MM, root_len / 2)
            - min(GOAL_INSET_MM, tip_len / 2)
        )
        last = g[path[-2]][path[-1]]["piece"]
        frac = 1.0 - min(GOAL_INSET_MM, tip_len / 2) / tip_len
        r_goal = last.r0 + frac * (last.r1 - last.r0)
        r_min = min([g[a][b]["r"] for a, b in zip(path[:-2], path[1:-1], strict=True)] + [last.r0, r_goal])
        truth = t.truth.goals[name]
        assert truth["route_length_mm"] == pytest.approx(length, abs=1e-4)
        assert truth["min_radius_mm"] == pytest.approx(r_min, abs=1e-5)
        assert truth["max_robot_diameter_mm"] == pytest.approx(2 * r_min * math.cos(math.pi / SEGMENTS), abs=1e-5)


def test_murray_law_and_counts():
    for depth in (1, 2, 3, 4):
        t = generate_murray(MurrayParams(depth=depth, asymmetry=0.6), seed=1)
        assert murray_residual(t.spec.pieces) < 1e-5
        assert t.truth.ends == 2**depth + 1 and t.truth.junctions == 2**depth - 1
    flat = generate_murray(MurrayParams(depth=3), seed=1).spec.lumen.extents[2]
    deep = generate_murray(MurrayParams(depth=3, three_d=True), seed=1).spec.lumen.extents[2]
    assert flat == pytest.approx(6.0, abs=0.01) and deep > 10.0  # a flat tree is one root diameter thick


def test_cones_match_the_seed_family():
    t = generate_cones(ConesParams(tip_diameters_mm=(1.0, 2.0, 3.0)), seed=0)
    tips = sorted(round(pc.r1 * 2, 6) for pc in t.spec.pieces[1:])
    assert tips == [1.0, 2.0, 3.0] and t.truth.ends == 4 and t.truth.junctions == 1


def test_deterministic_and_refusals(tmp_path):
    a = generate_murray(MurrayParams(depth=2, three_d=True), seed=5).write(tmp_path / "a")
    b = generate_murray(MurrayParams(depth=2, three_d=True), seed=5).write(tmp_path / "b")
    for name in ("world.toml", "twin.obj", "lumen.stl", "truth.json"):
        assert (a.parent / name).read_bytes() == (b.parent / name).read_bytes(), name
    with pytest.raises(SettingsError, match="come .* apart"):
        generate_murray(MurrayParams(depth=4, split_deg=30.0), seed=0)  # branches would cross
    with pytest.raises(SettingsError, match="at least 20"):
        ConesParams(n_cones=4, fan_deg=45.0)
    with pytest.raises(SettingsError, match="tip diameters"):
        ConesParams(tip_diameters_mm=(0.2, 1.0, 2.0))
    with pytest.raises(SettingsError, match="asymmetry"):
        MurrayParams(asymmetry=0.0)
