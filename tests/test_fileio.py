"""Output files: checked before the work, written whole or not at all (autonav/fileio.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from autonav.fileio import OutputPathError, atomic_path, check_writable, write_text_atomic


def test_check_writable_names_the_problem(tmp_path: Path) -> None:
    assert check_writable(tmp_path / "a.csv") == tmp_path / "a.csv"
    with pytest.raises(OutputPathError, match="does not exist"):
        check_writable(tmp_path / "missing" / "a.csv", "--out")
    with pytest.raises(OutputPathError, match="is a folder"):
        check_writable(tmp_path, "--out")
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputPathError, match="not writable"):
            check_writable(ro / "a.csv")


def test_an_error_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    p = tmp_path / "out.json"
    p.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("interrupted")
    assert p.read_text() == "old"
    assert sorted(q.name for q in tmp_path.iterdir()) == ["out.json"]


def test_a_finished_file_replaces_the_old_one_with_normal_permissions(tmp_path: Path) -> None:
    p = tmp_path / "out.html"
    write_text_atomic(p, "<html></html>")
    assert p.read_text() == "<html></html>"
    umask = os.umask(0)
    os.umask(umask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~umask
    assert sorted(q.name for q in tmp_path.iterdir()) == ["out.html"]
