"""Output files written whole or not at all, and checked before the work that fills them.

A run, a track or a benchmark report that ends with "cannot write" after minutes of work
loses that work; a file half-written when a signal arrives misleads whoever reads it. So
every output path is checked up front (:func:`check_writable`) and written through a
temporary file in the same folder that is renamed over the target when complete
(:func:`atomic_path`), which is atomic on POSIX and Windows.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from autonav.errors import SettingsError


class OutputPathError(SettingsError, OSError):
    """An output path cannot be written (no such folder, a folder, no permission)."""


def check_writable(path: str | os.PathLike[str], what: str = "output") -> Path:
    """``path`` as a Path, or :class:`OutputPathError` naming why a file cannot be written there.

    Nothing is created: the folder must exist and be writable, and the path must not be a folder.
    """
    p = Path(path)
    if str(path) == "":
        raise OutputPathError(f"{what}: empty path")
    if p.is_dir():
        raise OutputPathError(f"{what} {p}: is a folder, not a file")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise OutputPathError(f"{what} {p}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {p}: folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputPathError(f"{what} {p}: file is not writable")
    return p


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], what: str = "output") -> Iterator[Path]:
    """A temporary path beside ``path``; renamed over it when the block ends without an error.

    On an error (or a signal) the temporary file is removed and ``path`` is left as it was.
    The temporary name keeps the suffix, so writers that choose a format by it (OpenCV's
    video writer) still do.
    """
    p = check_writable(path, what)
    t = temp_beside(p)
    try:
        yield t
        commit(t, p)
    finally:
        with contextlib.suppress(FileNotFoundError):
            t.unlink()


def temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder, with ``path``'s suffix (for :func:`commit`)."""
    parent = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".part{path.suffix}", dir=parent)
    os.close(fd)
    return Path(tmp)


def commit(tmp: Path, path: Path) -> None:
    """Rename the finished ``tmp`` over ``path`` (atomic), with the permissions a new file would get."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make the output private
    os.replace(tmp, path)


def write_text_atomic(path: str | os.PathLike[str], text: str, what: str = "output") -> Path:
    """Write ``text`` (UTF-8) to ``path`` whole or not at all."""
    with atomic_path(path, what) as t:
        t.write_text(text, encoding="utf-8")
    return Path(path)
