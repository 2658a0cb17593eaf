"""What every benchmark shares: machine facts and atomic JSON results."""

from __future__ import annotations

import contextlib
import fcntl
import os
import platform
import shlex
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from r3l_torchrl.utils import atomic_file, code_version, write_json  # write_json re-exported

__all__ = [
    "CONFIGS",
    "RESULTS",
    "config_path",
    "locked",
    "machine",
    "write_json",
    "write_result",
    "write_text",
]

RESULTS = Path(__file__).resolve().parent / "results"
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def config_path(task_id: str, algo: str) -> Path:
    """The paper's settings, ``configs/paper/<task>-<algo>.toml`` (e.g. ``mountaincar-trpo.toml``);
    for a task the paper trains nothing on (Fetch, Hand), its preset ``configs/<task>-<algo>.toml``."""
    name = f"{task_id.split('/')[1].replace('Sparse-v0', '').lower()}-{algo}.toml"
    return CONFIGS / "paper" / name if (CONFIGS / "paper" / name).exists() else CONFIGS / name


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Holds an exclusive ``fcntl.flock`` on ``.<name>.lock`` beside ``path``, waiting for
    it: a results file that several invocations read, update and write back (two halves
    of a pair run side by side) is updated by one at a time, so none loses another's
    rows. Closing the lock file releases the lock (a killed process's too).

    Not :class:`r3l_torchrl._io.RunFolder`: that one refuses a held folder at once; a
    results update waits its turn."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(f".{path.name}.lock"), "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        yield


def machine() -> dict[str, Any]:
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            names = [ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "platform": platform.platform(),
    }


def stamp() -> dict[str, str]:
    """This invocation's command and the date (UTC), for a result and for each row that
    one invocation of a benchmark adds to a file that others wrote."""
    return {
        "command": " ".join(shlex.quote(a) for a in [sys.executable.rsplit("/", 1)[-1], *sys.argv]),
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_result(name: str, figures: dict[str, Any]) -> Path:
    """Writes ``benchmarks/results/<name>.json`` with the command and machine."""
    now = stamp()
    payload = {
        "benchmark": name,
        "command": now["command"],
        "machine": machine(),
        "code": code_version(),
        "date": now["date"],
        **figures,
    }
    return write_json(RESULTS / f"{name}.json", payload)


def write_text(path: Path, text: str) -> Path:
    """Writes a text result (a Markdown table) atomically: whole, or not at all."""
    return atomic_file(path, lambda tmp: Path(tmp).write_text(text))
