"""The assist's map of branch-v1 (trunk along +x to a junction at x = 60 mm, three branches)."""

from __future__ import annotations

import numpy as np
import pytest

from autonav.assist.field import AssistMap, build_assist_map
from autonav.episode.assets import WorldAssets
from autonav.world import World


def goals_of(world: World) -> list[tuple[str, np.ndarray]]:
    return [(g.name, np.asarray(g.position_mm, float)) for g in world.goals]


@pytest.fixture(scope="session")
def branch(worlds: dict[str, World]) -> World:
    return worlds["branch-v1"]


@pytest.fixture(scope="session")
def branch_map(branch: World) -> AssistMap:
    return build_assist_map(WorldAssets.of(branch).centerline, goals_of(branch), branch.robot.radius_mm)


# The END_B1 cone's true radius where its goal sits (branch-v1's truth pieces: 3 -> 0.5 mm over
# the branch, the goal at 93 % of it), mm.
END_B1_GOAL_RADIUS_MM = 0.667


def assert_b1_too_narrow(why: str) -> None:
    """``why`` closes END_B1 as too narrow, at a radius within 0.05 mm of the truth there."""
    import re

    m = re.fullmatch(r"too narrow \(r = (\d+\.\d+) mm\)", why)
    assert m, why
    assert abs(float(m.group(1)) - END_B1_GOAL_RADIUS_MM) <= 0.05, why
