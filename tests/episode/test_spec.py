"""The episode spec: plain data, JSON/TOML round trips, a stable id, named errors."""

from __future__ import annotations

import subprocess
import sys

import pytest

from autonav.episode.spec import EpisodeSpec, PerceptionSpec, PolicySpec
from autonav.errors import SettingsError
from autonav.sim.faults import FaultSettings


def _spec() -> EpisodeSpec:
    return EpisodeSpec(
        "branch-v1",
        seed=7,
        goal="END_B2",
        perception=PerceptionSpec(detector="classical", mode="ds", dose_photons_per_px=300.0),
        policy=PolicySpec("pursuit"),
        faults=FaultSettings(drop=0.3),
    )


def test_json_and_toml_round_trips_give_the_same_spec_and_id():
    s = _spec()
    assert EpisodeSpec.from_json(s.to_json()) == s
    assert EpisodeSpec.from_toml(s.to_toml()) == s
    assert EpisodeSpec.from_toml(s.to_toml()).id == s.id
    assert EpisodeSpec("branch-v1").id != s.id
    assert hash(s) == hash(EpisodeSpec.from_json(s.to_json()))  # frozen and hashable


def test_the_id_is_stable_across_processes():
    code = (
        "from autonav.episode.spec import EpisodeSpec, PerceptionSpec, PolicySpec;"
        "from autonav.sim.faults import FaultSettings;"
        "print(EpisodeSpec('branch-v1', seed=7, goal='END_B2', perception=PerceptionSpec(detector='classical',"
        " mode='ds', dose_photons_per_px=300.0), policy=PolicySpec('pursuit'), faults=FaultSettings(drop=0.3)).id)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == _spec().id


def test_bad_specs_are_refused_by_name():
    with pytest.raises(SettingsError, match="unknown controller 'snake'"):
        PolicySpec("snake")
    with pytest.raises(SettingsError, match=r"\[perception\] unknown key\(s\): colour"):
        EpisodeSpec.from_dict({"world": "maze-v1", "perception": {"colour": "red"}})
    with pytest.raises(SettingsError, match="unknown episode spec key"):
        EpisodeSpec.from_dict({"world": "maze-v1", "wrold": 1})
    with pytest.raises(SettingsError, match="max_time_s"):
        EpisodeSpec("maze-v1", max_time_s=float("nan"))
    with pytest.raises(SettingsError, match="not valid TOML"):
        EpisodeSpec.from_toml("world = ")
