"""The gymnasium base class shared by every sparse task of this package."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from r3l_torchrl.envs.snapshot import SnapshotLayout
from r3l_torchrl.envs.tasks import TaskSpec, get_task

__all__ = ["SparseTaskEnv"]


class SparseTaskEnv(gym.Env):
    """A gymnasium env whose reward, termination and horizon come from its :class:`TaskSpec`.

    Subclasses provide the physics (``_physics_*`` methods) and set ``task_id``; this
    class counts steps toward the horizon itself (so the counter is part of the
    snapshot; register these envs without gymnasium's ``TimeLimit``), computes the
    reward and the goal test on the observation through the one task definition, and
    implements the :class:`~r3l_torchrl.envs.snapshot.SnapshotEnv` protocol.

    ``step`` returns ``info["is_goal"]``: whether the new state is in the goal set.
    """

    task_id: ClassVar[str]
    metadata: dict[str, Any] = {"render_modes": []}  # (an instance attribute of gym.Env)
    action_space: gym.spaces.Box  # (gym.Env's are any Space; these tasks' are boxes)
    observation_space: gym.spaces.Box

    def __init__(self) -> None:
        self.task: TaskSpec = get_task(self.task_id)
        self._elapsed_steps = 0
        self._layout = SnapshotLayout(self.task_id, self._physics_state_size())
        self.snapshot_size: int = self._layout.size

    # --- what subclasses implement -------------------------------------------------
    def _physics_reset(self, rng: np.random.Generator) -> None:
        raise NotImplementedError

    def _physics_step(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def _observe(self) -> np.ndarray:
        raise NotImplementedError

    def _physics_state(self) -> np.ndarray:
        raise NotImplementedError

    def _set_physics_state(self, payload: np.ndarray, observe: bool = True) -> None:
        """Loads a payload; ``observe=False``: a step follows before anything is read."""
        raise NotImplementedError

    def _physics_state_size(self) -> int:
        raise NotImplementedError

    # --- gymnasium API ------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets to a start state; ``options={"snapshot": s}`` restores ``s`` instead."""
        super().reset(seed=seed)
        if options and "snapshot" in options:
            obs = self.restore_snapshot(options["snapshot"])
        else:
            self._physics_reset(self.np_random)
            self._elapsed_steps = 0
            obs = self._observe()
        return obs, {"is_goal": bool(self.task.is_goal(obs.astype(np.float64)))}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        space = self.action_space
        action = np.asarray(action, dtype=np.float64).reshape(space.shape)
        # np.clip's result, without its Python layers (this runs at every step).
        self._physics_step(np.minimum(np.maximum(action, space.low), space.high))
        self._elapsed_steps += 1
        obs = self._observe()
        state = obs.astype(np.float64)
        in_goal = bool(self.task.is_goal(state))
        reward = float(self.task.reward(state, in_goal))
        terminated = in_goal and self.task.terminate_at_goal
        truncated = (not terminated) and self._elapsed_steps >= self.task.horizon
        return obs, reward, terminated, truncated, {"is_goal": in_goal}

    # --- snapshot protocol ----------------------------------------------------------
    def save_snapshot(self) -> np.ndarray:
        """The physics state and the step counter, as ``[tag, steps, physics...]``."""
        return self._layout.pack(self._elapsed_steps, self._physics_state())

    def restore_snapshot(self, snapshot: np.ndarray) -> np.ndarray:
        """Restores a snapshot of this task and returns its observation.

        Raises:
            ValueError: wrong size or dtype, or a snapshot of another task.
        """
        self._load_snapshot(snapshot, observe=True)
        return self._observe()

    def _load_snapshot(self, snapshot: np.ndarray, observe: bool) -> None:
        steps, payload = self._layout.unpack(snapshot)
        self._set_physics_state(payload, observe=observe)
        self._elapsed_steps = steps

    def step_from(
        self, snapshot: np.ndarray, action: np.ndarray
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """``restore_snapshot(snapshot)`` then ``step(action)``, in one call.

        What a planner does at every iteration. The result, and the state the env is
        left in, equal the two calls'; this one skips what only the restored state's
        observation needed: forming it, and on a MuJoCo task that reads nothing MuJoCo
        derives from the state (Reacher) the forward pass, which the step recomputes.

        Raises:
            ValueError: as :meth:`restore_snapshot`.
        """
        self._load_snapshot(snapshot, observe=False)
        return self.step(action)

    def step_from_batch(
        self, snapshots: np.ndarray, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`step_from` for each row, then :meth:`save_snapshot`, in one call.

        What the batched planner does at every iteration. The rows step one after
        another through the simulator (``B`` snapshots, ``B`` actions); the per-step
        bookkeeping (clipping, goal test, reward, flags) runs once on the batch. Every
        row equals what ``step_from`` and ``save_snapshot`` return; the env is left in
        the last row's new state.

        Args:
            snapshots: ``[B, snapshot_size]``.
            actions: ``[B, *action_space.shape]`` (or ``[B, prod(shape)]``).

        Returns:
            ``(observation [B, d] float32, reward [B], terminated [B], truncated [B],
            is_goal [B], snapshot [B, snapshot_size])``.

        Raises:
            ValueError: snapshots of the wrong shape or dtype or from another task, or
                actions of the wrong shape; checked before any step.
        """
        snapshots = self._layout.check_batch(snapshots)
        n, space = len(snapshots), self.action_space
        actions = np.asarray(actions, dtype=np.float64)
        if actions.shape[:1] != (n,) or actions.size != n * int(np.prod(space.shape)):
            raise ValueError(f"{self.task_id}: expected actions [{n}, *{space.shape}], got shape {actions.shape}")
        actions = np.minimum(np.maximum(actions.reshape(n, *space.shape), space.low), space.high)
        obs = np.empty((n, *self.observation_space.shape), dtype=np.float32)
        out = np.empty((n, self.snapshot_size))
        steps = np.empty(n, dtype=np.int64)
        load, advance, observe, save = (self._load_snapshot, self._physics_step, self._observe, self.save_snapshot)
        for i in range(n):
            load(snapshots[i], False)
            advance(actions[i])
            self._elapsed_steps += 1
            obs[i] = observe()
            out[i] = save()
            steps[i] = self._elapsed_steps
        in_goal, reward, terminated, truncated = self.task.outcome(obs.astype(np.float64), steps)
        return obs, reward, terminated, truncated, in_goal, out

    @property
    def elapsed_steps(self) -> int:
        return self._elapsed_steps
