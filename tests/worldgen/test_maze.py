"""Generated mazes: deterministic, and their truth right against the mesh and the cell graph."""

from __future__ import annotations

import json

import networkx as nx
import pytest

from autonav.errors import SettingsError
from autonav.worldgen.maze import MazeParams, generate_maze

FAMILIES = [
    MazeParams(rows=4, cols=5),
    MazeParams(rows=5, cols=4, algorithm="kruskal"),
    MazeParams(rows=5, cols=5, braid=1.0),
    MazeParams(
        rows=3, cols=6, algorithm="kruskal", braid=0.5, cell_mm=10.0, width_mm=6.0, height_mm=4.0, robot_diameter_mm=3.0
    ),
    MazeParams(rows=3, cols=4, levels=2, level_mm=14.0),
    MazeParams(rows=3, cols=3, levels=3, braid=0.5, algorithm="kruskal"),
    MazeParams(rows=4, cols=6, algorithm="prim", braid=0.3),
    MazeParams(rows=5, cols=5, algorithm="wilson"),
    MazeParams(rows=3, cols=4, levels=2, algorithm="wilson", level_mm=14.0),
]
ROUND = [MazeParams(rows=4, cols=5, shape="round"), MazeParams(rows=3, cols=3, levels=2, braid=1.0, shape="round")]


@pytest.mark.parametrize("params", FAMILIES)
def test_the_mesh_is_closed_and_has_the_analytic_volume(params):
    for seed in range(3):
        m = generate_maze(params, seed)
        lumen = m.spec.lumen
        assert lumen.is_watertight and lumen.is_winding_consistent
        assert lumen.volume == pytest.approx(m.truth.volume_mm3, rel=1e-9)
        assert m.spec.pieces[0].r0 == 0.5 * min(params.width_mm, params.height_mm)
        # Genus: a closed surface with g handles has Euler number 2 - 2 g; each loop is a handle.
        assert lumen.euler_number == 2 - 2 * m.truth.loops


@pytest.mark.parametrize("params", ROUND)
def test_round_corridors_are_closed_with_the_genus_of_their_loops(params):
    import math

    m = generate_maze(params, 1)
    lumen, t = m.spec.lumen, m.truth
    assert lumen.is_watertight and lumen.is_winding_consistent and lumen.euler_number == 2 - 2 * t.loops
    r = 0.5 * params.width_mm
    assert t.volume_mm3 is None and t.max_robot_diameter_mm == pytest.approx(2 * r * math.cos(math.pi / 64))
    # Between the inscribed polygonal tube and the round one: the corridors' union minus overlaps.
    n_open, n_cells = len(t.openings), params.levels * params.rows * params.cols
    upper = n_open * math.pi * r**2 * params.cell_mm + n_cells * 4 / 3 * math.pi * r**3
    lower = n_open * math.pi * (r * math.cos(math.pi / 64)) ** 2 * (params.cell_mm - 2 * r)
    assert lower < lumen.volume < upper


@pytest.mark.parametrize("params", FAMILIES + ROUND)
def test_topology_and_route_follow_the_cell_graph(params):
    for seed in range(3):
        m = generate_maze(params, seed)
        t = m.truth
        g = nx.Graph(t.openings)
        assert g.number_of_nodes() == params.levels * params.rows * params.cols and nx.is_connected(g)
        assert t.loops == g.number_of_edges() - g.number_of_nodes() + 1
        if params.braid == 0:
            assert t.loops == 0 and nx.is_tree(g)
        assert t.ends == sum(1 for c in g if g.degree(c) == 1)
        assert t.junctions == sum(1 for c in g if g.degree(c) >= 3)
        end = (params.levels - 1, params.rows - 1, params.cols - 1)
        assert len(t.route_cells) - 1 == nx.shortest_path_length(g, (0, 0, 0), end)
        steps = list(zip(t.route_cells[:-1], t.route_cells[1:], strict=True))
        shafts = sum(1 for a, b in steps if a[0] != b[0])
        assert t.route_length_mm == pytest.approx((len(steps) - shafts) * params.cell_mm + shafts * params.level_mm)
        if params.levels > 1:
            assert any(a[0] != b[0] for a, b in t.openings)  # the levels are joined by shafts
        if params.shape == "box":
            assert t.max_robot_diameter_mm == min(params.width_mm, params.height_mm)
        assert len(m.spec.pieces) == g.number_of_edges()


def test_braiding_removes_dead_ends_and_makes_loops():
    perfect = generate_maze(MazeParams(rows=6, cols=6), seed=4).truth
    braided = generate_maze(MazeParams(rows=6, cols=6, braid=1.0), seed=4).truth
    assert perfect.loops == 0 and braided.loops > 0
    assert braided.ends <= 2  # only START and END may stay dead ends


def test_same_seed_same_files_other_seed_other_maze(tmp_path):
    p = MazeParams(rows=4, cols=4, braid=0.3)
    a = generate_maze(p, 7).write(tmp_path / "a")
    b = generate_maze(p, 7).write(tmp_path / "b")
    for name in ("world.toml", "twin.obj", "lumen.stl", "truth.json"):
        assert (a.parent / name).read_bytes() == (b.parent / name).read_bytes(), name
    assert generate_maze(p, 8).truth.openings != generate_maze(p, 7).truth.openings
    truth = json.loads((a.parent / "truth.json").read_text())
    assert truth["seed"] == 7 and truth["params"]["braid"] == 0.3 and truth["loops"] == generate_maze(p, 7).truth.loops


def test_bad_parameters_are_refused_by_name():
    with pytest.raises(SettingsError, match="unknown maze algorithm 'eller'"):
        MazeParams(algorithm="eller")
    with pytest.raises(SettingsError, match="round corridors"):
        MazeParams(shape="round", width_mm=7.0, height_mm=5.0)
    with pytest.raises(SettingsError, match="braid"):
        MazeParams(braid=1.5)
    with pytest.raises(SettingsError, match="width_mm"):
        MazeParams(width_mm=12.0, cell_mm=12.0)
    with pytest.raises(SettingsError, match="robot_diameter_mm"):
        MazeParams(robot_diameter_mm=7.0)
    with pytest.raises(SettingsError, match="level_mm"):
        MazeParams(levels=2, level_mm=7.0, height_mm=7.0)
    with pytest.raises(SettingsError, match="levels"):
        MazeParams(levels=4)
    with pytest.raises(SettingsError, match="seed"):
        generate_maze(MazeParams(), seed=-1)
