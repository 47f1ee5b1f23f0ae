"""Meshes with known centerlines, built with manifold3d."""

from __future__ import annotations

import math

import manifold3d as mf
import numpy as np
import pytest
import trimesh

SEG = 48


def _frame(d: np.ndarray) -> np.ndarray:
    z = d / np.linalg.norm(d)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def tube(a, b, r0, r1=None) -> mf.Manifold:
    a, b = np.asarray(a, float), np.asarray(b, float)
    m = mf.Manifold.cylinder(float(np.linalg.norm(b - a)), r0, r0 if r1 is None else r1, SEG)
    return m.transform(np.column_stack([_frame(b - a), a]))


def to_mesh(m: mf.Manifold) -> trimesh.Trimesh:
    g = m.to_mesh64()
    return trimesh.Trimesh(np.asarray(g.vert_properties)[:, :3], np.asarray(g.tri_verts), process=False)


def union(*parts: mf.Manifold) -> trimesh.Trimesh:
    return to_mesh(mf.Manifold.batch_boolean(list(parts), mf.OpType.Add))


@pytest.fixture(scope="session")
def straight_tube() -> trimesh.Trimesh:
    """Tube along x from 0 to 40 mm, radius 2 mm (flat caps)."""
    return to_mesh(tube((0, 0, 0), (40, 0, 0), 2.0))


@pytest.fixture(scope="session")
def y_junction() -> trimesh.Trimesh:
    """Trunk (0..30 mm along x, r 2) splitting at (30,0,0) into two 30 mm branches at +-40 deg."""
    j = np.array([30.0, 0, 0])
    parts = [tube((0, 0, 0), j, 2.0), mf.Manifold.sphere(2.0, SEG).translate(tuple(j))]
    for ang in (40.0, -40.0):
        e = j + 30 * np.array([math.cos(math.radians(ang)), math.sin(math.radians(ang)), 0])
        parts.append(tube(j, e, 2.0))
    return union(*parts)


def box_corridor(a, b, half: float, height: float) -> mf.Manifold:
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    L = float(np.linalg.norm(d))
    u = d / L
    rot = np.column_stack([u, np.cross([0, 0, 1.0], u), [0, 0, 1.0]])
    m = mf.Manifold.cube((L + 2 * half, 2 * half, height), center=True)
    return m.transform(np.column_stack([rot, 0.5 * (a + b)]))


@pytest.fixture(scope="session")
def t_junction() -> trimesh.Trimesh:
    """Square 4 x 4 mm corridors: bar from (0,0) to (40,0), stem from (20,0) to (20,25)."""
    return union(box_corridor((0, 0, 0), (40, 0, 0), 2.0, 4.0), box_corridor((20, 0, 0), (20, 25, 0), 2.0, 4.0))


@pytest.fixture(scope="session")
def flat_maze() -> trimesh.Trimesh:
    """A 2-D phantom: 4 mm wide, 1.5 mm thin channels; path (0,0)->(30,0)->(30,20) with a dead end (15,0)->(15,12)."""
    h, t = 2.0, 1.5
    return union(
        box_corridor((0, 0, 0), (30, 0, 0), h, t),
        box_corridor((30, 0, 0), (30, 20, 0), h, t),
        box_corridor((15, 0, 0), (15, 12, 0), h, t),
    )


@pytest.fixture(scope="session")
def torus() -> trimesh.Trimesh:
    """Torus loop, major radius 15 mm, tube radius 2 mm, in the z = 0 plane."""
    return trimesh.creation.torus(major_radius=15.0, minor_radius=2.0, major_sections=96, minor_sections=32)
