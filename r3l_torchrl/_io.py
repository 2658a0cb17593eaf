"""Atomic writes: a file or a folder appears whole, or not at all (an interrupted run
loses nothing already finished)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["atomic_dir", "atomic_file", "code_version", "write_json"]

_ROOT = Path(__file__).resolve().parents[1]  # the checkout, for an editable install


def code_version() -> dict[str, Any]:
    """The package version and, from a git checkout, its commit and whether the tracked
    code (``r3l_torchrl/``, ``configs/``, ``benchmarks/*.py``) differs from it; ``None``
    for both outside a checkout (an installed wheel)."""
    from r3l_torchrl import __version__

    commit = dirty = None
    if (_ROOT / "pyproject.toml").is_file() and (_ROOT / ".git").exists():
        commit = _git("rev-parse", "HEAD")
        status = _git("status", "--porcelain", "--untracked-files=no", "--",
                      "r3l_torchrl", "configs", "benchmarks/*.py") if commit else None
        dirty = None if status is None else bool(status)
    return {"version": __version__, "git_commit": commit, "git_dirty": dirty}


def _git(*args: str) -> str | None:
    """``git -C <checkout> ARGS``'s output, or ``None`` when git fails or is missing."""
    try:
        done = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True,
                              timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def atomic_file(path: Path, write: Callable[[str], Any]) -> Path:
    """Calls ``write(tmp_path)``, then renames the temporary file onto ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path: Path, payload: Any) -> Path:
    """Writes ``payload`` as indented JSON, atomically."""
    return atomic_file(path, lambda tmp: Path(tmp).write_text(json.dumps(payload, indent=2) + "\n"))


def atomic_dir(final: Path, write: Callable[[Path], Any]) -> None:
    """Calls ``write(tmp_dir)``, then renames the temporary folder onto ``final``.

    An existing ``final`` is moved aside first and removed after the rename.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}."))
    try:
        write(tmp)
        if final.exists():
            old = final.with_name(f".{final.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
