"""Shared fixtures: the built-in worlds and writable copies of them."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from autonav.world import World, resolve_world, worlds_dir

WORLD_IDS = ["straight-v1", "branch-v1", "maze-v1", "aorta-v1"]


@pytest.fixture(scope="session")
def worlds() -> dict[str, World]:
    return {w: resolve_world(w) for w in WORLD_IDS}


@pytest.fixture
def world_copy(tmp_path: Path):
    """Copy a built-in world into tmp_path and return its world.toml path."""

    def make(world_id: str) -> Path:
        dst = tmp_path / world_id
        shutil.copytree(worlds_dir() / world_id, dst)
        return dst / "world.toml"

    return make
