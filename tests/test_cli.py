"""The command-line contract: JSON shapes and exit codes."""

from __future__ import annotations

import json
import subprocess
import sys

from autonav.cli import main


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "autonav", *args], capture_output=True, text=True, timeout=300)


def test_worlds_json_lists_the_four_worlds():
    r = run("worlds", "--json")
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert {x["id"] for x in rows} >= {"straight-v1", "branch-v1", "maze-v1", "aorta-v1"}
    for x in rows:
        assert {"id", "robot", "start", "goals", "mesh"} <= set(x)
        assert isinstance(x["goals"], list) and all(isinstance(g, str) for g in x["goals"])
        assert x["mesh"]["watertight"] is True and x["mesh"]["volume_mm3"] > 0
    maze = next(x for x in rows if x["id"] == "maze-v1")
    assert maze["robot"]["kind"] == "bead" and maze["goals"] == ["END"]


def test_show_json_and_bad_world(capsys):
    assert main(["show", "branch-v1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["goals"] == ["END_B1", "END_B2", "END_B3"]
    assert main(["show", "no-such-world"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown world 'no-such-world'" in err[0]


def test_show_html_writes_self_contained_page(tmp_path):
    out = tmp_path / "maze.html"
    r = run("show", "maze-v1", "--html", str(out))
    assert r.returncode == 0, r.stderr
    html = out.read_text()
    assert "<html" in html.lower() and len(html) > 100_000  # meshcat's JS and the scene are inlined
