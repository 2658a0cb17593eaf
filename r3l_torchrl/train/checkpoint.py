"""Checkpoints: the run's typed progress (:class:`RunState`) and its objects, saved atomically."""

from __future__ import annotations

import errno
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import torch

from r3l_torchrl._io import atomic_file
from r3l_torchrl.explore.config import FORMAT

__all__ = ["BufferState", "Checkpoint", "RunState"]

_LOW_DISK = 64 << 20  # free bytes under which a failed checkpoint write is taken for a full disk


@dataclass
class RunState:
    """Where a training run stands; saved in every checkpoint.

    Attributes:
        timestep: timesteps so far on the run's one axis (exploration's first).
        iteration: RL iterations so far (TRPO batches; DDPG blocks of
            ``num_envs x horizon`` timesteps).
        explore_timesteps: exploration's share of ``timestep``.
        curve: ``(timestep, return, success_rate)`` of every evaluation.
        curve_wall: the run's wall-clock seconds at each evaluation's timestep
            (exploration, pretraining and earlier evaluations included), aligned with the end of ``curve``: a run
            resumed from a checkpoint written before this field has fewer.
        wall_seconds: the run's wall-clock seconds when its last checkpoint was written,
            over every stretch of it (a resumed run counts on from there; work lost to an
            interruption and done again is counted once).
        explore: exploration's summary (runs, demos, timesteps, demo return), once done.
        pretrain: behaviour cloning's summary (loss, evaluation), once done.
        code: the code each stretch of the run ran (``from_timestep`` and the version).
        rl_start: the timestep refinement started at (DDPG's noise and ``--max-kl-end``'s
            trust region decay from it).
        updates: DDPG's and TD3's gradient updates so far (TD3's actor learns on every
            ``td3_policy_delay``-th).

    DDPG's episodes in flight are the RL env's (its ``sim_state_dict``, in the
    checkpoint beside this state); a resumed run's collector goes on with them.
    """

    timestep: int = 0
    iteration: int = 0
    explore_timesteps: int = 0
    curve: list[tuple[int, float, float]] = field(default_factory=list)
    explore: dict[str, Any] | None = None
    pretrain: dict[str, Any] | None = None
    code: list[dict[str, Any]] = field(default_factory=list)
    rl_start: int | None = None
    curve_wall: list[float] = field(default_factory=list)
    wall_seconds: float = 0.0
    updates: int = 0

    def __post_init__(self) -> None:
        self._since = time.perf_counter()  # this stretch's clock starts with the state

    def count_from(self, since: float) -> None:
        """Starts this stretch's clock at ``since`` (a ``time.perf_counter()`` reading)."""
        self._since = since

    def elapsed(self) -> float:
        """The run's wall-clock seconds so far: ``wall_seconds`` plus this stretch's."""
        return self.wall_seconds + time.perf_counter() - self._since

    def evaluate(self, run: Callable[[], dict[str, float]], *, record: bool = True) -> dict[str, float]:
        """``run()``'s evaluation (``return``, ``success_rate``, ...), recorded in ``curve``
        at the current timestep unless ``record`` is off, with the wall-clock read before
        it ran."""
        wall = self.elapsed()
        ev = run()
        if record:
            self.curve.append((self.timestep, ev["return"], ev["success_rate"]))
            self.curve_wall.append(round(wall, 2))
        return ev

    def to_dict(self) -> dict[str, Any]:
        """The fields, ``wall_seconds`` brought up to now (what a checkpoint saves)."""
        return {**{f.name: getattr(self, f.name) for f in fields(self)}, "wall_seconds": round(self.elapsed(), 2)}


class Checkpoint:
    """Saves and restores named ``state_dict`` holders and the run's progress, atomically.

    :meth:`load` reads the file once (progress and random states at once);
    :meth:`restore` then hands each object its saved state, when it has one.
    """

    def __init__(self, path: Path, env: Any) -> None:
        self.path, self.env = path, env
        self._objects: dict[str, Any] = {}
        self._torch_rng: torch.Tensor | None = None

    def save(self, objects: dict[str, Any], state: RunState) -> None:
        # The RL env's episodes in flight (DDPG carries them across iterations) and its
        # start-state generator: BatchedClassicEnv's and LoopedTaskEnv's sim_state_dict.
        sim = getattr(self.env, "sim_state_dict", None)
        payload = {
            "format": FORMAT,
            "objects": {k: v.state_dict() for k, v in objects.items()},
            "state": state.to_dict(),
            "torch_rng": torch.get_rng_state(),
            "env": None if sim is None else sim(),
        }
        try:
            atomic_file(self.path, lambda tmp: torch.save(payload, tmp))
        except (RuntimeError, OSError) as err:
            # torch reports a full disk as "unexpected pos ...": say what it is.
            if shutil.disk_usage(self.path.parent).free < _LOW_DISK:
                raise OSError(errno.ENOSPC, f"no space left on device writing {self.path}") from err
            raise

    def load(self) -> RunState | None:
        """The saved progress (``None`` without a checkpoint); sets the random states.

        Raises:
            SystemExit: a checkpoint of another format version, naming the file.
        """
        if not self.path.exists():
            return None
        try:
            payload = torch.load(self.path, weights_only=False)
        except Exception as err:  # (torch raises several kinds for a damaged file)
            raise SystemExit(
                f"{self.path} cannot be read ({type(err).__name__}: {err}); it is damaged: "
                "start a new run with another --out"
            ) from None
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            found = payload.get("format", "none") if isinstance(payload, dict) else "none"
            raise SystemExit(
                f"{self.path} was written by another version of r3l_torchrl (format "
                f"{found}, this one reads {FORMAT}); start a new run with another --out"
            )
        self._objects = payload["objects"]
        try:
            state = RunState(**payload["state"])
        except TypeError:  # a field this version does not have
            raise SystemExit(
                f"{self.path} was written by another version of r3l_torchrl (its progress has "
                f"{sorted(payload['state'])}); start a new run with another --out"
            ) from None
        self._torch_rng = payload["torch_rng"]
        torch.set_rng_state(self._torch_rng)
        if payload["env"] is not None:
            self.env.load_sim_state_dict(payload["env"])
        return state

    def restore(self, objects: dict[str, Any]) -> set[str]:
        """Loads each object's saved state; returns the names that had one.

        When the checkpoint holds all of ``objects`` it was written after they were
        built, so the random state is set again: building them (a critic's
        initialisation) drew from it after :meth:`load` had set it.
        """
        for name, obj in objects.items():
            if name in self._objects:
                obj.load_state_dict(self._objects[name])
        if self._objects and set(objects) <= set(self._objects) and self._torch_rng is not None:
            torch.set_rng_state(self._torch_rng)
        return set(objects) & set(self._objects)


class BufferState:
    """A replay buffer's filled rows and write cursor, as ``state_dict`` / ``load_state_dict``.

    TorchRL's own ``ReplayBuffer.state_dict`` holds the whole preallocated storage
    (1M rows: 650 MB on Hand Reach), written at every checkpoint.
    """

    def __init__(self, buffer: Any) -> None:
        self.buffer = buffer

    def state_dict(self) -> dict[str, Any]:
        n = len(self.buffer)
        return {"rows": self.buffer[:n] if n else None, "writer": self.buffer.writer.state_dict()}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        if len(self.buffer):
            raise RuntimeError("BufferState.load_state_dict needs an empty buffer")
        if saved["rows"] is not None:
            self.buffer.extend(saved["rows"])
        self.buffer.writer.load_state_dict(saved["writer"])
