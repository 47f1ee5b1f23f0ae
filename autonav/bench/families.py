"""The world families a suite draws from, and their truth in one shape.

Each family maps a parameter dict (the suite's grid, ranges and fixed values) to its
generator's frozen params dataclass (validated on construction) and generates the world.
:func:`normalized_truth` gives every family's truth the same keys, so the tasks score any
world alike: ``ends``, ``junctions``, ``loops`` and, per goal, ``route_length_mm`` and
``max_robot_diameter_mm`` (mm).
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from autonav.errors import SettingsError
from autonav.worldgen.build import GeneratedWorld
from autonav.worldgen.maze import GeneratedMaze, MazeParams, generate_maze
from autonav.worldgen.tree import ConesParams, GeneratedTree, MurrayParams, generate_cones, generate_murray
from autonav.worldgen.tube import GeneratedTube, TubeParams, generate_tube

# Set-up keys a suite may give (or draw) per world besides the family's own parameters.
SETUP_KEYS = ("pulse_rate_pps", "magnet_moment_A_m2")


@dataclass(frozen=True)
class Family:
    name: str
    params: type
    generate: Callable[[Any, int], GeneratedWorld]

    def make_params(self, values: Mapping[str, Any]) -> Any:
        """The params dataclass for ``values``; unknown keys and bad values are named errors."""
        known = {f.name for f in dataclasses.fields(self.params)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise SettingsError(
                f"family {self.name!r}: unknown parameter(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})"
            )
        vals = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
        try:
            return self.params(**vals)
        except SettingsError as exc:
            raise SettingsError(f"family {self.name!r}: {exc}") from None
        except TypeError as exc:  # e.g. a string where a number belongs
            raise SettingsError(f"family {self.name!r}: bad parameter value ({exc})") from None


FAMILIES: dict[str, Family] = {
    "maze": Family("maze", MazeParams, generate_maze),
    "cones": Family("cones", ConesParams, generate_cones),
    "murray": Family("murray", MurrayParams, generate_murray),
    "tube": Family("tube", TubeParams, generate_tube),
}


def family(name: str) -> Family:
    if name not in FAMILIES:
        raise SettingsError(f"unknown generator {name!r} (known: {', '.join(FAMILIES)})")
    return FAMILIES[name]


def with_setup(gen: GeneratedWorld, setup: Mapping[str, float]) -> GeneratedWorld:
    """The generated world with the suite's imaging and magnet set-up applied."""
    if not setup:
        return gen
    spec = gen.spec
    imaging, magnet = dict(spec.imaging), dict(spec.magnet)
    if "pulse_rate_pps" in setup:
        imaging["pulse_rate_pps"] = float(setup["pulse_rate_pps"])
    if "magnet_moment_A_m2" in setup:
        magnet["moment_A_m2"] = float(setup["magnet_moment_A_m2"])
    return dataclasses.replace(gen, spec=dataclasses.replace(spec, imaging=imaging, magnet=magnet))  # type: ignore[type-var]


def generate(family_name: str, params: Mapping[str, Any], seed: int, setup: Mapping[str, float]) -> GeneratedWorld:
    """The world of this family, parameters, seed and set-up (deterministic)."""
    fam = family(family_name)
    return with_setup(fam.generate(fam.make_params(params), seed), setup)


def normalized_truth(gen: GeneratedWorld) -> dict[str, Any]:
    """Every family's truth in one shape (mm): topology counts and, per goal, route length and largest robot."""
    if isinstance(gen, GeneratedMaze):
        t = gen.truth
        goals = {
            "END": {
                "route_length_mm": t.route_length_mm,
                "max_robot_diameter_mm": t.max_robot_diameter_mm,
                "moves": t.route_moves,
            }
        }
        return {"ends": t.ends, "junctions": t.junctions, "loops": t.loops, "goals": goals, "volume_mm3": t.volume_mm3}
    if isinstance(gen, GeneratedTree):
        return {"ends": gen.truth.ends, "junctions": gen.truth.junctions, "loops": 0, "goals": dict(gen.truth.goals)}
    if isinstance(gen, GeneratedTube):
        tt = gen.truth
        goals = {"END": {"route_length_mm": tt.route_length_mm, "max_robot_diameter_mm": tt.max_robot_diameter_mm}}
        return {"ends": 2, "junctions": 0, "loops": 0, "goals": goals}
    raise TypeError(f"no truth for {type(gen).__name__}")


def ensure_world(
    folder: Path, family_name: str, params: Mapping[str, Any], seed: int, setup: Mapping[str, float]
) -> Path:
    """The world folder, generated once: written to a temporary folder and renamed into place.

    Several workers may ask for the same world at once; the first rename wins and the others
    drop their copy (the files are byte-identical). Returns the folder's ``world.toml``.
    """
    toml = folder / "world.toml"
    if (folder / "truth.json").exists():
        return toml
    gen = generate(family_name, params, seed, setup)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    try:
        gen.write(tmp)
        truth = {"family": family_name, "generator": gen.truth_json(), "normalized": normalized_truth(gen)}
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1) + "\n", encoding="utf-8")
        try:
            os.rename(tmp, folder)
        except OSError:
            if not (folder / "truth.json").exists():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return toml


def read_truth(folder: Path) -> dict[str, Any]:
    """The normalized truth of a generated world folder."""
    return json.loads((folder / "truth.json").read_text(encoding="utf-8"))["normalized"]  # type: ignore[no-any-return]
