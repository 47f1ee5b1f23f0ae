"""The package's structure: no import cycles, the layering, declared dependencies, one CLI."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import networkx as nx
import pytest

ROOT = Path(__file__).resolve().parent.parent
PKG = ROOT / "autonav"

# Bottom-up layers: a module may import only from its own layer or those below it.
LAYERS: list[tuple[str, ...]] = [
    ("autonav", "autonav.errors", "autonav.messages"),
    ("autonav.geometry", "autonav.world", "autonav.worldgen"),
    (  # physics
        "autonav.control.magnetics",
        "autonav.control.robots",
        "autonav.control.locomotion",
        "autonav.control.contact",
        "autonav.control.arm",
    ),
    ("autonav.perception", "autonav.planning", "autonav.control", "autonav.sim"),
    ("autonav.loop",),
    ("autonav.episode", "autonav.runner"),
    ("autonav.assist",),
    ("autonav.bench",),
    ("autonav.viz",),
    ("autonav.cli", "autonav.__main__"),
]


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = p.relative_to(ROOT).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


def _imports(path: Path, name: str) -> set[str]:
    """Every autonav module ``path`` imports, at module level or inside functions."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)
    return {m for m in found if m == "autonav" or m.startswith("autonav.")}


def _graph() -> nx.DiGraph:
    mods = _modules()
    g = nx.DiGraph()
    g.add_nodes_from(mods)
    for name, path in mods.items():
        for m in _imports(path, name):
            # An import of a parent package (``from autonav.control import magnetics``) is not a dependency on it.
            if m in mods and m != name and not name.startswith(m + "."):
                g.add_edge(name, m)
    return g


def _layer(mod: str) -> int:
    best, depth = -1, -1
    for i, members in enumerate(LAYERS):
        for m in members:
            if (mod == m or mod.startswith(m + ".")) and len(m) > depth:
                best, depth = i, len(m)
    return best


def test_no_import_cycles_inside_the_package():
    cycles = list(nx.simple_cycles(_graph()))
    assert cycles == [], f"import cycles: {cycles[:5]}"


def test_every_import_goes_down_the_layers():
    g = _graph()
    unplaced = [m for m in g if _layer(m) < 0]
    assert unplaced == [], f"modules in no layer: {unplaced}"
    up = [(a, b) for a, b in g.edges if _layer(b) > _layer(a)]
    assert up == [], f"imports that go up a layer: {up}"
    library = [
        a for a, b in g.edges if b.startswith("autonav.cli") and not a.startswith(("autonav.cli", "autonav.__main__"))
    ]
    assert library == [], f"library code importing the CLI: {library}"


def test_every_package_folder_is_listed_in_pyproject():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    listed = set(cfg["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in PKG.rglob("__init__.py")}
    assert found | {"autonav.builtin_worlds", "autonav.models"} == listed
    assert cfg["tool"]["setuptools"]["package-dir"]["autonav.builtin_worlds"] == "worlds"


# Import name -> distribution name for third-party modules whose names differ.
DIST = {"cv2": "opencv-python-headless", "skimage": "scikit-image", "zmq": "pyzmq", "yaml": "pyyaml", "PIL": "pillow"}


def test_every_third_party_import_is_declared():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    declared = {d.split(">")[0].split("=")[0].split("<")[0].strip().lower() for d in cfg["project"]["dependencies"]}
    stdlib = set(sys.stdlib_module_names)
    missing = set()
    for path in PKG.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module]
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module
                else []
            )
            for n in names:
                top = n.split(".")[0]
                if top in stdlib or top == "autonav" or top == "__future__":
                    continue
                if DIST.get(top, top).lower() not in declared:
                    missing.add(f"{path.relative_to(ROOT)}: {top}")
    assert not missing, sorted(missing)


@pytest.mark.parametrize("args", [["--help"], ["run", "--help"]])
def test_the_three_entry_points_are_one_tool(args):
    outs = []
    for cmd in ([sys.executable, "-m", "autonav"], [sys.executable, "-m", "autonav.cli"]):
        r = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        outs.append(r.stdout)
    assert outs[0] == outs[1]
    if args == ["--help"]:
        for c in ("worlds", "show", "centerline", "plan", "sim", "run", "detect", "track"):
            assert c in outs[0]
