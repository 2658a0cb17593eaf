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

__all__ = [
    "FolderInUse",
    "RunFolder",
    "atomic_dir",
    "atomic_file",
    "check_out_dir",
    "clean_leftovers",
    "code_version",
    "memmap_checked",
    "swap_dir",
    "write_json",
]

_ROOT = Path(__file__).resolve().parents[1]  # the checkout, for an editable install


def code_version() -> dict[str, Any]:
    """The package version and, from a git checkout, its commit and whether the tracked
    code (``r3l_torchrl/``, ``configs/``, ``benchmarks/*.py``) differs from it; ``None``
    for both outside a checkout (an installed wheel)."""
    from r3l_torchrl import __version__

    commit = dirty = None
    if (_ROOT / "pyproject.toml").is_file() and (_ROOT / ".git").exists():
        commit = _git("rev-parse", "HEAD")
        status = (
            _git("status", "--porcelain", "--untracked-files=no", "--", "r3l_torchrl", "configs", "benchmarks/*.py")
            if commit
            else None
        )
        dirty = None if status is None else bool(status)
    return {"version": __version__, "git_commit": commit, "git_dirty": dirty}


def _git(*args: str) -> str | None:
    """``git -C <checkout> ARGS``'s output, or ``None`` when git fails or is missing."""
    try:
        done = subprocess.run(["git", "-C", str(_ROOT), *args], capture_output=True, text=True, timeout=10)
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


# --------------------------------------------------------------------------- run folders
LOCK_NAME = ".lock"


class FolderInUse(SystemExit):
    """Another live process holds the run folder's lock."""


class RunFolder:
    """A run folder owned by this process: ``fcntl.flock`` on ``DIR/.lock``, held until
    :meth:`release` (or the process ends: a dead process's lock never blocks).

    Taking it creates the folder; the caller checks everything that can be checked
    before that (:func:`check_out_dir`). A second process on the same folder gets
    :class:`FolderInUse` at once, naming the holder's PID and start time. Leftovers of a
    killed process (temporary files and folders, superseded result versions) are removed
    once the lock is held.
    """

    def __init__(self, path: Path | str) -> None:
        import fcntl
        import time

        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = ""
            for _ in range(50):  # the holder names itself just after taking the lock: give it 0.5 s
                holder = os.pread(self._fd, 200, 0).decode(errors="replace").strip()
                if holder:
                    break
                time.sleep(0.01)
            os.close(self._fd)
            raise FolderInUse(
                f"{self.path} is in use by {holder or 'another process'}; wait for it or use another --out"
            ) from None
        os.ftruncate(self._fd, 0)
        started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime())
        os.pwrite(self._fd, f"process {os.getpid()} (started {started})\n".encode(), 0)
        clean_leftovers(self.path)

    def release(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> RunFolder:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.release()


def check_out_dir(path: Path | str) -> Path:
    """``--out`` before any work: not a file, and writable where it is or would be made.

    Raises:
        SystemExit: one line naming the problem.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise SystemExit(f"--out {path} is a file, not a folder")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise SystemExit(f"--out {path}: {probe} is not writable")
    return path


def clean_leftovers(folder: Path) -> None:
    """Removes what a killed writer left in ``folder`` and its ``trees/``: temporary files
    and folders (``.NAME.*``) and result versions no ``NAME`` link points to."""
    for where in (folder, folder / "trees"):
        if not where.is_dir():
            continue
        live = {os.readlink(p) for p in where.iterdir() if p.is_symlink() and not p.name.startswith(".")}
        for entry in where.iterdir():
            if not entry.name.startswith(".") or entry.name == LOCK_NAME or entry.name in live:
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)


def swap_dir(final: Path, write: Callable[[Path], Any]) -> None:
    """A folder result that may be replaced, replaced in one rename: ``final`` is a link to
    a version folder ``.NAME.v-*``; ``write(version)`` fills a new one, a new link is
    renamed onto ``final``, and the old version is removed. A reader sees the old
    version or the new one, whole; a kill leaves at most an unlinked version, which
    :func:`clean_leftovers` removes.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    version = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.v-"))
    link = final.with_name(f".{final.name}.link-{version.name}")
    try:
        write(version)
        os.symlink(version.name, link)
        old = os.readlink(final) if final.is_symlink() else None
        if final.exists() and not final.is_symlink():
            raise SystemExit(f"{final} is a folder of an older layout; remove it or use another --out")
        os.replace(link, final)
    except BaseException:
        link.unlink(missing_ok=True)
        shutil.rmtree(version, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(final.parent / old, ignore_errors=True)


def memmap_checked(td: Any, path: Path | str) -> None:
    """``td.memmap(path)`` after checking that the disk has room for it: a full disk under
    a memory map is a SIGBUS, not an error. Raises ``OSError(ENOSPC)`` instead."""
    import errno

    path = Path(path)
    need = sum(t.numel() * t.element_size() for t in td.values(True, True))
    where = path if path.exists() else path.parent
    free = shutil.disk_usage(where).free
    if free < need + (1 << 20):
        raise OSError(errno.ENOSPC, f"no space left on device writing {path} ({need} bytes, {free} free)")
    td.memmap(path, copy_existing=True)
