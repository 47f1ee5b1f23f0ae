"""Suite files: which worlds to generate, which tasks to run on them, and the problems that makes.

A suite is a TOML file::

    name = "smoke"
    tier = "smoke"
    description = "..."
    timeout_s = 300          # per run (wall clock)
    retries = 1              # re-runs after a worker is lost

    [[worlds]]               # one stratum of worlds
    name = "maze-small"      # the stratum's label (default: the family)
    family = "maze"          # maze | cones | murray | tube
    count = 2                # worlds per grid point (seeds seed, seed + 1, ...)
    seed = 0
    grid = { algorithm = ["prim", "wilson"], braid = [0.0, 0.5] }   # every combination
    ranges = { cell_mm = [10.0, 14.0] }      # drawn per world from its seed (ints: inclusive)
    params = { rows = 3, cols = 4 }          # fixed
    setup = { pulse_rate_pps = [10.0, 15.0] }  # imaging / magnet set-up, fixed or drawn

    [[tasks]]
    kind = "centerline"      # centerline | plan | loop

    [[tasks]]
    kind = "assist"          # a simulated operator at the controls (``autonav assist --operator sim``)
    modes = ["teleop", "assist"]
    operators = ["goal", "wrong-branch"]   # goal | wrong-branch | pusher | hands-off
    operator_noise = 0.6
    operator_lag_s = 0.2
    seeds = [0, 1]           # also perception, max_time_s, goals, share, strata as for loop

    [[tasks]]
    kind = "loop"
    controllers = ["mpc", "pursuit"]
    perception = "truth"     # truth | xray
    seeds = [0, 1]
    max_time_s = 60.0
    faults = ["", "drop=0.3"]
    goals = "first"          # first | all
    share = 0.25             # stratified subset: this share of each stratum's worlds
    strata = ["maze-small"]  # only these strata (default: all)

Every problem (a world and one task on it) has a stable id: a hash of its world's spec and
its task's spec, so the same problem has the same id in every suite and every run.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
import zlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from autonav.bench.families import FAMILIES, SETUP_KEYS, family
from autonav.control.stack import CONTROLLERS
from autonav.errors import SettingsError
from autonav.sim.faults import FaultSettings

TASKS = ("centerline", "plan", "loop", "assist")
RUNS = ("loop", "assist")  # closed-loop task kinds: one run per unit, seeds
ASSIST_MODES = ("teleop", "assist", "auto")
OPERATOR_KINDS = ("goal", "wrong-branch", "pusher", "hands-off")
PERCEPTIONS = ("truth", "xray")
# Bump a family's version when its generator's output (files or truth) changes for the same params
# and seed: its worlds get new keys, so stored results of the old worlds are never mixed in.
GENERATOR_VERSIONS = {"maze": 2, "cones": 3, "murray": 3, "tube": 2}

_SUITE_KEYS = {"name", "tier", "description", "timeout_s", "retries", "worlds", "tasks", "schema"}
_WORLD_KEYS = {"name", "family", "count", "seed", "grid", "ranges", "params", "setup"}
_TASK_KEYS = {
    "kind",
    "controllers",
    "perception",
    "seeds",
    "max_time_s",
    "faults",
    "goals",
    "share",
    "strata",
    "margin_mm",
    "detector",
    "dose_photons_per_px",
    "modes",
    "operators",
    "operator_noise",
    "operator_lag_s",
}


def _digest(obj: Any, n: int = 16) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:n]


@dataclass(frozen=True)
class WorldDraw:
    """One generated world of a suite: family, resolved parameters, seed and set-up.

    ``key`` names its folder under ``OUT/worlds`` (family + hash of everything that makes it).
    """

    family: str
    stratum: str
    params: Mapping[str, Any]
    seed: int
    setup: Mapping[str, float]

    @property
    def spec(self) -> dict[str, Any]:
        return {
            "family": self.family,
            "params": dict(self.params),
            "seed": self.seed,
            "setup": dict(self.setup),
            "generator_version": GENERATOR_VERSIONS[self.family],
        }

    @property
    def key(self) -> str:
        return f"{self.family}-{_digest(self.spec, 12)}"


@dataclass(frozen=True)
class TaskSpec:
    """One task as run on one world (a suite's task entry expanded: one controller, seed, fault set).

    An ``assist`` task's ``controller`` is ``MODE/OPERATOR`` (``assist/goal``): the column the
    reports group runs by.
    """

    kind: str
    goal: str | None = None
    controller: str | None = None
    perception: str | None = None
    seed: int = 0
    max_time_s: float = 60.0
    faults: str = ""
    margin_mm: float = 0.1
    detector: str = "learned"
    dose_photons_per_px: float = 2000.0
    operator_noise: float = 0.6
    operator_lag_s: float = 0.2

    @property
    def mode(self) -> str | None:
        return self.controller.split("/")[0] if self.kind == "assist" and self.controller else None

    @property
    def operator(self) -> str | None:
        return self.controller.split("/")[1] if self.kind == "assist" and self.controller else None

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "goal": self.goal}
        if self.kind == "assist":
            d.update(
                controller=self.controller,
                mode=self.mode,
                operator=self.operator,
                operator_noise=self.operator_noise,
                operator_lag_s=self.operator_lag_s,
                perception=self.perception,
                seed=self.seed,
                max_time_s=self.max_time_s,
            )
            return d
        if self.kind == "plan":
            d["margin_mm"] = self.margin_mm
        if self.kind == "loop":
            d.update(
                controller=self.controller,
                perception=self.perception,
                seed=self.seed,
                max_time_s=self.max_time_s,
                faults=self.faults,
            )
            if self.perception == "xray":
                d.update(detector=self.detector, dose_photons_per_px=self.dose_photons_per_px)
        return d


@dataclass(frozen=True)
class Problem:
    """A world and one task on it; ``id`` is stable across suites and runs."""

    world: WorldDraw
    task: TaskSpec

    @property
    def id(self) -> str:
        return _digest({"world": self.world.spec, "task": self.task.to_json()})

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "world_key": self.world.key,
            "world": self.world.spec,
            "task": self.task.to_json(),
            "stratum": self.world.stratum,
        }


@dataclass(frozen=True)
class Suite:
    """A parsed, validated suite file."""

    name: str
    tier: str
    description: str
    timeout_s: float
    retries: int
    worlds: tuple[WorldDraw, ...]
    tasks: tuple[dict[str, Any], ...]
    text_hash: str
    path: str | None = None
    problems: tuple[Problem, ...] = field(default=(), repr=False)

    @property
    def task_kinds(self) -> list[str]:
        return sorted({t["kind"] for t in self.tasks}, key=TASKS.index)

    def summary(self) -> dict[str, Any]:
        """``autonav bench list --json`` entry."""
        return {
            "name": self.name,
            "tier": self.tier,
            "runs": len(self.problems),
            "worlds": len(self.worlds),
            "tasks": self.task_kinds,
            "families": sorted({w.family for w in self.worlds}),
            "description": self.description,
            "file": self.path,
        }


# ----------------------------------------------------------------------------- parsing


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise SettingsError(f"{where}: {v!r} is not a finite number")
    return float(v)


def _draw(where: str, rng: np.random.Generator, rng_spec: Any) -> float | int:
    if not (isinstance(rng_spec, list) and len(rng_spec) == 2):
        raise SettingsError(f"{where}: a range is [low, high], got {rng_spec!r}")
    lo, hi = (_number(where, x) for x in rng_spec)
    if lo > hi:
        raise SettingsError(f"{where}: range [{lo:g}, {hi:g}] has low > high")
    if all(isinstance(x, int) and not isinstance(x, bool) for x in rng_spec):
        return int(rng.integers(int(lo), int(hi) + 1))
    return round(float(rng.uniform(lo, hi)), 3)


def _check_keys(where: str, d: Mapping[str, Any], known: set[str]) -> None:
    unknown = sorted(set(d) - known)
    if unknown:
        raise SettingsError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(known))})")


def _worlds(entries: Any) -> list[WorldDraw]:
    if not isinstance(entries, list) or not entries:
        raise SettingsError("suite: no [[worlds]] entries")
    out: list[WorldDraw] = []
    names: set[str] = set()
    for i, e in enumerate(entries):
        where = f"worlds[{i}]"
        if not isinstance(e, dict):
            raise SettingsError(f"{where}: must be a table")
        _check_keys(where, e, _WORLD_KEYS)
        if "family" not in e:
            raise SettingsError(f"{where}: no family (known: {', '.join(FAMILIES)})")
        fam = family(str(e["family"]))
        name = str(e.get("name", fam.name))
        if name in names:
            raise SettingsError(f"{where}: stratum name {name!r} used twice")
        names.add(name)
        where = f"worlds[{i}] ({name})"
        count, seed0 = e.get("count", 1), e.get("seed", 0)
        if not (isinstance(count, int) and count >= 1) or not (isinstance(seed0, int) and seed0 >= 0):
            raise SettingsError(f"{where}: count must be an integer >= 1 and seed >= 0")
        grid, ranges = e.get("grid", {}), e.get("ranges", {})
        fixed, setup = e.get("params", {}), e.get("setup", {})
        for label, d in (("grid", grid), ("ranges", ranges), ("params", fixed), ("setup", setup)):
            if not isinstance(d, dict):
                raise SettingsError(f"{where}: {label} must be a table")
        for k, v in grid.items():
            if not isinstance(v, list) or not v:
                raise SettingsError(f"{where}: grid {k!r} is empty (a list of values is needed)")
        _check_keys(f"{where} setup", setup, set(SETUP_KEYS))
        both = sorted((set(grid) & set(ranges)) | (set(grid) & set(fixed)) | (set(ranges) & set(fixed)))
        if both:
            raise SettingsError(f"{where}: {', '.join(both)} given more than once (grid, ranges, params)")
        keys = list(grid)
        seed = seed0
        for combo in itertools.product(*(grid[k] for k in keys)):
            for _ in range(count):
                rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
                params = {**fixed, **dict(zip(keys, combo, strict=True))}
                for k in sorted(ranges):
                    params[k] = _draw(f"{where} ranges.{k}", rng, ranges[k])
                st: dict[str, float] = {}
                for k in sorted(setup):
                    v = setup[k]
                    st[k] = _draw(f"{where} setup.{k}", rng, v) if isinstance(v, list) else _number(where, v)
                fam.make_params(params)  # validate now: a bad value is named before anything runs
                out.append(WorldDraw(fam.name, name, params, seed, st))
                seed += 1
    return out


def _tasks(entries: Any, strata: set[str]) -> list[dict[str, Any]]:
    if not isinstance(entries, list) or not entries:
        raise SettingsError("suite: no [[tasks]] entries")
    out = []
    for i, t in enumerate(entries):
        where = f"tasks[{i}]"
        if not isinstance(t, dict):
            raise SettingsError(f"{where}: must be a table")
        _check_keys(where, t, _TASK_KEYS)
        kind = t.get("kind")
        if kind not in TASKS:
            raise SettingsError(f"{where}: unknown task kind {kind!r} (known: {', '.join(TASKS)})")
        t = dict(t)
        t.setdefault("goals", "first" if kind in RUNS else "all")
        if t["goals"] not in ("first", "all"):
            raise SettingsError(f"{where}: goals must be 'first' or 'all', got {t['goals']!r}")
        share = _number(f"{where} share", t.get("share", 1.0))
        if not 0 < share <= 1:
            raise SettingsError(f"{where}: share must be in (0, 1], got {share:g}")
        t["share"] = share
        only = t.get("strata", sorted(strata))
        if not isinstance(only, list) or not only or set(only) - strata:
            raise SettingsError(f"{where}: strata {only!r}: unknown or empty (known: {', '.join(sorted(strata))})")
        t["strata"] = only
        if kind == "assist":
            for key, known, default in (
                ("modes", ASSIST_MODES, ["teleop", "assist"]),
                ("operators", OPERATOR_KINDS, ["goal"]),
            ):
                v = t.setdefault(key, default)
                if not isinstance(v, list) or not v or set(v) - set(known):
                    raise SettingsError(f"{where}: {key} {v!r} (known: {', '.join(known)})")
            for key, hi in (("operator_noise", 10.0), ("operator_lag_s", 10.0)):
                v = _number(f"{where} {key}", t.setdefault(key, 0.6 if key == "operator_noise" else 0.2))
                if not 0 <= v <= hi:
                    raise SettingsError(f"{where}: {key} must be in [0, {hi:g}], got {v:g}")
            t.setdefault("faults", [""])
        if kind in RUNS:
            if kind == "loop":
                ctrl = t.setdefault("controllers", ["mpc"])
                if not isinstance(ctrl, list) or not ctrl or set(ctrl) - set(CONTROLLERS):
                    raise SettingsError(f"{where}: controllers {ctrl!r} (known: {', '.join(CONTROLLERS)})")
            if t.setdefault("perception", "truth") not in PERCEPTIONS:
                raise SettingsError(f"{where}: perception {t['perception']!r} (known: {', '.join(PERCEPTIONS)})")
            seeds = t.setdefault("seeds", [0])
            if not isinstance(seeds, list) or not seeds or any(not isinstance(s, int) or s < 0 for s in seeds):
                raise SettingsError(f"{where}: seeds must be a non-empty list of integers >= 0")
            mt = _number(f"{where} max_time_s", t.setdefault("max_time_s", 60.0))
            if mt <= 0:
                raise SettingsError(f"{where}: max_time_s must be positive")
            faults = t.setdefault("faults", [""])
            if kind == "assist" and faults != [""]:
                raise SettingsError(f"{where}: faults are for loop tasks")
            if not isinstance(faults, list) or not faults:
                raise SettingsError(f"{where}: faults must be a non-empty list of strings ('' for none)")
            for f in faults:
                try:
                    FaultSettings.parse(str(f))
                except SettingsError as exc:
                    raise SettingsError(f"{where}: {exc}") from None
        if kind == "plan" and _number(f"{where} margin_mm", t.setdefault("margin_mm", 0.1)) < 0:
            raise SettingsError(f"{where}: margin_mm must be >= 0")
        out.append(t)
    return out


def _subset(worlds: list[WorldDraw], share: float, strata: list[str]) -> list[WorldDraw]:
    """A stratified, deterministic share of the worlds: per stratum, the first in hash order."""
    out = []
    for s in strata:
        mine = sorted((w for w in worlds if w.stratum == s), key=lambda w: w.key)
        out += mine[: max(1, math.ceil(share * len(mine) - 1e-9))] if mine else []
    return sorted(out, key=worlds.index)


def _goal_names(w: WorldDraw, which: str) -> list[str]:
    """Goal names of a world without generating it (each family's naming rule)."""
    if w.family in ("maze", "tube"):
        return ["END"]
    if which == "first":
        return ["END_1"]
    fam = family(w.family)
    p = fam.make_params(w.params)
    n = p.n_cones if w.family == "cones" else 2**p.depth
    return [f"END_{i + 1}" for i in range(n)]


def expand(worlds: list[WorldDraw], tasks: list[dict[str, Any]]) -> list[Problem]:
    """Every (world, task) problem of the suite, in a stable order."""
    out: list[Problem] = []
    for t in tasks:
        chosen = _subset(worlds, t["share"], t["strata"])
        for w in chosen:
            for goal in _goal_names(w, t["goals"]):
                if t["kind"] == "assist":
                    for mode, kind, seed in itertools.product(t["modes"], t["operators"], t["seeds"]):
                        out.append(
                            Problem(
                                w,
                                TaskSpec(
                                    "assist",
                                    goal=goal,
                                    controller=f"{mode}/{kind}",
                                    perception=t["perception"],
                                    seed=seed,
                                    max_time_s=float(t["max_time_s"]),
                                    operator_noise=float(t["operator_noise"]),
                                    operator_lag_s=float(t["operator_lag_s"]),
                                ),
                            )
                        )
                    continue
                if t["kind"] != "loop":
                    out.append(
                        Problem(
                            w,
                            TaskSpec(
                                t["kind"],
                                goal=goal if t["kind"] == "plan" else None,
                                margin_mm=float(t.get("margin_mm", 0.1)),
                            ),
                        )
                    )
                    if t["kind"] == "centerline":
                        break
                    continue
                for ctrl, seed, faults in itertools.product(t["controllers"], t["seeds"], t["faults"]):
                    out.append(
                        Problem(
                            w,
                            TaskSpec(
                                "loop",
                                goal=goal,
                                controller=ctrl,
                                perception=t["perception"],
                                seed=seed,
                                max_time_s=float(t["max_time_s"]),
                                faults=_canon_faults(str(faults)),
                                detector=str(t.get("detector", "learned")),
                                dose_photons_per_px=float(t.get("dose_photons_per_px", 2000.0)),
                            ),
                        )
                    )
    seen: set[str] = set()
    unique = []
    for p in out:  # the same problem named twice (overlapping task entries) runs once
        if p.id not in seen:
            seen.add(p.id)
            unique.append(p)
    return unique


def _canon_faults(text: str) -> str:
    """A fault string in one spelling (keys sorted, defaults dropped), so equal faults hash alike."""
    fs = FaultSettings.parse(text)
    default = FaultSettings().to_json()
    return ",".join(f"{k}={v:g}" for k, v in sorted(fs.to_json().items()) if v != default[k])


def parse_suite(text: str, path: str | None = None) -> Suite:
    """Parse and validate a suite file's text; every mistake is a named :class:`SettingsError`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SettingsError(f"suite {path or ''}: not valid TOML ({exc})") from None
    _check_keys("suite", data, _SUITE_KEYS)
    name = data.get("name")
    if not isinstance(name, str) or not name:
        raise SettingsError("suite: no name")
    timeout = _number("suite timeout_s", data.get("timeout_s", 600.0))
    retries = data.get("retries", 1)
    if timeout <= 0 or not isinstance(retries, int) or retries < 0:
        raise SettingsError("suite: timeout_s must be positive and retries an integer >= 0")
    worlds = _worlds(data.get("worlds"))
    tasks = _tasks(data.get("tasks"), {w.stratum for w in worlds})
    return Suite(
        name=name,
        tier=str(data.get("tier", name)),
        description=str(data.get("description", "")),
        timeout_s=timeout,
        retries=retries,
        worlds=tuple(worlds),
        tasks=tuple(tasks),
        text_hash=hashlib.sha256(text.encode()).hexdigest(),
        path=path,
        problems=tuple(expand(worlds, tasks)),
    )


def builtin_suites() -> dict[str, str]:
    """Name -> file text of the suites that ship with the package (``autonav/bench/suites``)."""
    root = resources.files("autonav.bench.suites")
    return {
        p.name[:-5]: p.read_text(encoding="utf-8")
        for p in sorted(root.iterdir(), key=lambda p: p.name)
        if p.name.endswith(".toml")
    }


def load_suite(name_or_file: str | Path) -> Suite:
    """A built-in suite by name (``smoke``) or a suite file by path."""
    builtin = builtin_suites()
    if str(name_or_file) in builtin:
        return parse_suite(builtin[str(name_or_file)], path=f"builtin:{name_or_file}")
    p = Path(name_or_file)
    if not p.is_file():
        raise SettingsError(f"no suite {str(name_or_file)!r}: not a built-in ({', '.join(builtin)}) nor a file")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SettingsError(f"suite {p}: cannot read ({exc})") from None
    return parse_suite(text, path=str(p))
