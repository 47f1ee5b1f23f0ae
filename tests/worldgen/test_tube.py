"""Generated tubes: closed, the curvature limit held, route and narrowest radius against the pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autonav.errors import SettingsError
from autonav.worldgen.build import SEGMENTS
from autonav.worldgen.tube import TubeParams, generate_tube

TUBES = [
    TubeParams(),
    TubeParams(three_d=False, bends=5, tortuosity=0.4),
    TubeParams(stenosis=0.5),
    TubeParams(aneurysm=1.0),
]


@pytest.mark.parametrize("params", TUBES)
def test_truth_follows_the_pieces(params):
    t = generate_tube(params, seed=1)
    assert t.spec.lumen.is_watertight and t.spec.lumen.is_winding_consistent
    P = np.array([pc.start for pc in t.spec.pieces] + [t.spec.pieces[-1].end])
    r = np.array([pc.r0 for pc in t.spec.pieces] + [t.spec.pieces[-1].r1])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    assert t.truth.route_length_mm == pytest.approx(arc[-1] - 8.0, abs=1e-4)  # START and END 4 mm inside the ends
    inner = r[(arc >= 4.0) & (arc <= arc[-1] - 4.0)]
    assert inner.min() >= t.truth.min_radius_mm - 1e-6 and t.truth.min_radius_mm >= r.min() - 1e-6
    assert t.truth.max_robot_diameter_mm == pytest.approx(2 * t.truth.min_radius_mm * math.cos(math.pi / SEGMENTS))
    assert t.truth.min_bend_radius_mm >= params.min_bend_ratio * r.max() - 1e-6
    if params.stenosis:
        assert t.truth.min_radius_mm == pytest.approx(params.radius_mm * (1 - params.stenosis), rel=0.02)
    if params.aneurysm:
        assert r.max() == pytest.approx(params.radius_mm * (1 + params.aneurysm), rel=0.02)
    start, end = np.array(t.spec.start[1]), np.array(t.spec.goals[0][1])
    assert np.linalg.norm(start - P[0]) == pytest.approx(4.0, abs=0.05)
    assert np.linalg.norm(end - P[-1]) == pytest.approx(4.0, abs=0.05)


def test_a_straight_tube_has_the_prism_volume():
    t = generate_tube(TubeParams(bends=0, length_mm=60.0), seed=0)
    r = 2.0
    assert t.spec.lumen.volume == pytest.approx(
        SEGMENTS / 2 * r * r * math.sin(2 * math.pi / SEGMENTS) * 60.0, rel=1e-6
    )


def test_deterministic_and_refusals(tmp_path):
    a = generate_tube(TubeParams(stenosis=0.3), seed=3).write(tmp_path / "a")
    b = generate_tube(TubeParams(stenosis=0.3), seed=3).write(tmp_path / "b")
    for name in ("world.toml", "lumen.stl", "truth.json"):
        assert (a.parent / name).read_bytes() == (b.parent / name).read_bytes(), name
    assert generate_tube(TubeParams(), seed=4).truth != generate_tube(TubeParams(), seed=3).truth
    with pytest.raises(SettingsError, match="stenosis"):
        TubeParams(stenosis=0.9)
    with pytest.raises(SettingsError, match="min_bend_ratio"):
        TubeParams(min_bend_ratio=1.0)
    with pytest.raises(SettingsError, match="pieces"):
        TubeParams(length_mm=1000.0, step_mm=1.0)
