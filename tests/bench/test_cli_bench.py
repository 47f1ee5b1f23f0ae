"""``autonav bench``: the command-line contract (JSON keys, exit codes, named errors)."""

from __future__ import annotations

import json

from autonav.cli import main


def _json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_list_names_runs_and_tasks(capsys):
    assert main(["bench", "list", "--json"]) == 0
    suites = {s["name"]: s for s in _json(capsys)}
    assert {"smoke", "standard", "faults", "heldout"} <= set(suites)
    for s in suites.values():
        assert {"name", "runs", "tasks"} <= set(s) and s["runs"] > 0


def test_run_prints_the_contract_and_resumes(tiny_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bench", "run", str(tiny_file), "--out", str(out), "--json", "--quiet", "--limit", "2"]) == 0
    first = _json(capsys)
    assert list(first)[:7] == ["suite", "out", "runs", "done", "new", "failed", "seconds"]
    assert first["suite"] == "tiny" and 0 < first["done"] == first["new"] < first["runs"]
    assert main(["bench", "run", str(tiny_file), "--out", str(out), "--json", "--quiet"]) == 0
    second = _json(capsys)
    assert second["done"] == second["runs"] and second["new"] == second["runs"] - first["done"]
    assert second["failed"] == 0
    assert main(["bench", "report", str(out)]) == 0
    assert (out / "report.html").is_file()
    assert main(["bench", "compare", str(out), str(out), "--json"]) == 0
    assert _json(capsys)["shared_problems"] == second["runs"]


def test_generate_writes_world_folders_with_truth(tiny_file, tmp_path, capsys):
    assert main(["bench", "generate", str(tiny_file), "--out", str(tmp_path), "--json"]) == 0
    res = _json(capsys)
    assert res["worlds"] == 3 and res["refused"] == 0
    folders = [p for p in (tmp_path / "worlds").iterdir() if p.is_dir()]
    assert len(folders) == 3 and all((f / "truth.json").is_file() and (f / "world.toml").is_file() for f in folders)
    # autonav opens them like any world.
    assert main(["centerline", str(folders[0]), "--json"]) == 0


def test_bad_suite_and_bad_flags_exit_2_with_a_named_error(tiny_file, tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(tiny_file.read_text().replace('family = "maze"', 'family = "labyrinth"'))
    assert main(["bench", "run", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown generator 'labyrinth'" in capsys.readouterr().err
    assert main(["bench", "run", "no-such-suite", "--out", str(tmp_path / "o")]) == 2
    assert "not a built-in" in capsys.readouterr().err
    assert main(["bench", "run", str(tiny_file), "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "workers" in capsys.readouterr().err
    assert main(["bench", "report", str(tmp_path / "empty")]) == 2
    assert "no results.sqlite" in capsys.readouterr().err


def test_tasks_flag_runs_only_those_kinds(tiny_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["bench", "run", str(tiny_file), "--out", str(out), "--json", "--quiet", "--tasks", "centerline"]) == 0
    res = _json(capsys)
    assert res["failed"] == 0 and res["done"] == res["runs"]
    import csv

    kinds = {r["task"] for r in csv.DictReader(open(out / "runs.csv"))}
    assert kinds == {"centerline"}
    assert main(["bench", "run", str(tiny_file), "--out", str(out), "--tasks", "centreline"]) == 2
    assert "--tasks: suite tiny has no centreline task" in capsys.readouterr().err
