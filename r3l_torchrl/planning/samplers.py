"""State samplers and success criteria, the planner's pluggable parts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from r3l_torchrl.envs.tasks import TaskSpec

__all__ = [
    "GoalAtRest",
    "GoalBiasedSampler",
    "GoalReached",
    "MinReturn",
    "StateSampler",
    "SuccessCriterion",
    "UniformSampler",
    "task_success",
]


class StateSampler:
    """Draws ``s_rand`` in the planner's normalised space ``[-1, 1]^d``.

    After each :meth:`sample`, ``last_goal_dims`` holds the dimensions that were drawn
    from the goal set (an index array), or ``None`` for a uniform draw.
    """

    dim: int
    last_goal_dims: np.ndarray | None = None

    def set_root(self, root_state: np.ndarray) -> None:
        """Called when a tree is started, with the root's (env-space) state."""

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def sample_batch(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws ``[n, dim]`` (a loop by default; ``last_goal_dims`` is the last's)."""
        return np.stack([self.sample(rng) for _ in range(n)])


class UniformSampler(StateSampler):
    """Uniform in ``[-1, 1]^d`` (Assumption 1, after normalisation by the task's bounds)."""

    def __init__(self, dim: int) -> None:
        self.dim = dim

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, self.dim)


class GoalBiasedSampler(StateSampler):
    """Uniform, but with probability ``p_g`` the goal dimensions come from the goal set.

    The task's ``goal_values(root_state, rng)`` gives values for ``goal_dims``, which
    are normalised and written over those dimensions of a uniform sample (the
    authors' scheme: the other dimensions stay random). The task's ``static_dims``
    (constant within an episode, like Reacher's target) are always the root's: no
    action moves them, so sampling them would only bend the steering direction.

    Raises:
        ValueError: ``p_g`` outside ``[0, 1]``; and at :meth:`set_root`, a goal sampler
            whose values do not match ``goal_dims``.
    """

    def __init__(self, task: TaskSpec, p_g: float = 0.05) -> None:
        if not 0.0 <= p_g <= 1.0:
            raise ValueError(f"p_g (goal sampling probability) must be in [0, 1], got {p_g}")
        self.task, self.p_g, self.dim = task, float(p_g), task.state_dim
        self._dims = np.asarray(task.goal_dims, dtype=np.int64)
        self._static = np.asarray(task.static_dims, dtype=np.int64)
        self._root: np.ndarray | None = None
        self._root_norm: Any = None  # the root, normalised (an array once set_root ran)

    def set_root(self, root_state: np.ndarray) -> None:
        root = np.asarray(root_state, dtype=np.float64)
        if root.shape != (self.dim,):
            raise ValueError(f"{self.task.id}: root state has shape {root.shape}, the task's state has ({self.dim},)")
        values = np.asarray(self.task.goal_values(root, np.random.default_rng(0)))
        if values.shape != self._dims.shape:
            raise ValueError(
                f"{self.task.id}: goal sampler returned values of shape {values.shape} "
                f"for {len(self._dims)} goal dimensions {tuple(self._dims)}"
            )
        self._root = root
        self._root_norm = self.task.normalize(root)

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        s = rng.uniform(-1.0, 1.0, self.dim)
        self.last_goal_dims = None
        if self.p_g and rng.random() < self.p_g:
            if self._root is None:
                raise RuntimeError("GoalBiasedSampler.set_root was not called")
            full = self.task.state_low.copy()
            full[self._dims] = self.task.goal_values(self._root, rng)
            s[self._dims] = self.task.normalize(full)[self._dims]
            self.last_goal_dims = self._dims
        if self._static.size:
            s[self._static] = self._root_norm[self._static]
        return s

    def sample_batch(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` draws at once, each distributed as :meth:`sample`'s."""
        s = rng.uniform(-1.0, 1.0, (n, self.dim))
        if self.p_g:
            if self._root is None:
                raise RuntimeError("GoalBiasedSampler.set_root was not called")
            for i in np.flatnonzero(rng.random(n) < self.p_g):
                full = self.task.state_low.copy()
                full[self._dims] = self.task.goal_values(self._root, rng)
                s[i, self._dims] = self.task.normalize(full)[self._dims]
        if self._static.size:
            s[:, self._static] = self._root_norm[self._static]
        self.last_goal_dims = None
        return s


class SuccessCriterion:
    """Decides whether a new node solves the problem.

    Called for every node added, with keywords: ``is_goal`` (the new state is in the
    task's goal set), ``ret`` (the return from the root to it), ``episode_end`` (the
    episode ends there: terminated or at the horizon) and ``state`` (the new state, an
    array ``[d]`` in the env's own observation space).
    """

    def __call__(self, *, is_goal: bool, ret: float, episode_end: bool, state: np.ndarray) -> bool:
        raise NotImplementedError


@dataclass(frozen=True)
class GoalReached(SuccessCriterion):
    """Success when the new state is in the task's goal set."""

    def __call__(self, *, is_goal: bool, ret: float, episode_end: bool, state: np.ndarray) -> bool:
        return bool(is_goal)


@dataclass(frozen=True)
class MinReturn(SuccessCriterion):
    """Success when a trajectory's return reaches ``threshold`` (Theorem 2, no goal set).

    Args:
        threshold: the minimum (undiscounted) return ``R_hat``.
        at_episode_end: count only nodes where the episode ends (terminated or at the
            horizon), so the return is that of a whole episode; with ``False`` any
            node whose return from the root reaches the threshold succeeds.
    """

    threshold: float
    at_episode_end: bool = True

    def __call__(self, *, is_goal: bool, ret: float, episode_end: bool, state: np.ndarray) -> bool:
        return ret >= self.threshold and (episode_end or not self.at_episode_end)


@dataclass(frozen=True)
class GoalAtRest(SuccessCriterion):
    """Success at a goal state whose velocities are all within ``max_speed`` of zero.

    A stricter goal for the planner than the task's own (not in the paper): on tasks
    whose goal set must be held, not just touched (Pendulum, Cartpole Swingup, whose
    reward is paid for every step in the goal set), the paper's planner stops at the
    first goal state, which its paths reach at speed (Pendulum: 2.3-3.8 rad/s past the
    top), so behaviour cloning learns to swing through the goal. Arriving at rest is
    where holding it starts. The reward and the task's goal set are unchanged.

    Args:
        dims: the velocity dimensions of the state (``TaskSpec.velocity_dims``).
        max_speed: the bound on ``|state[dims]|``, in the env's own units.
    """

    dims: tuple[int, ...]
    max_speed: float
    _index: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.dims:
            raise ValueError("GoalAtRest needs at least one velocity dimension")
        if not self.max_speed > 0:
            raise ValueError(f"GoalAtRest max_speed must be > 0, got {self.max_speed}")
        object.__setattr__(self, "_index", np.asarray(self.dims, dtype=np.int64))

    def __call__(self, *, is_goal: bool, ret: float, episode_end: bool, state: np.ndarray) -> bool:
        return bool(is_goal) and bool(np.abs(state[self._index]).max() <= self.max_speed)


def task_success(task: TaskSpec, goal_at_rest: float = 0.0) -> SuccessCriterion:
    """The planner's success criterion for ``task``: reaching its goal set
    (:class:`GoalReached`, the paper's), or with ``goal_at_rest > 0`` reaching it with
    every velocity within that bound (:class:`GoalAtRest` on ``task.velocity_dims``).

    Raises:
        ValueError: ``goal_at_rest < 0``, or ``> 0`` on a task that names no velocities.
    """
    if not goal_at_rest >= 0:
        raise ValueError(f"goal_at_rest must be >= 0, got {goal_at_rest}")
    if not goal_at_rest:
        return GoalReached()
    if not task.velocity_dims:
        raise ValueError(f"{task.id} names no velocity dimensions (TaskSpec.velocity_dims)")
    return GoalAtRest(task.velocity_dims, float(goal_at_rest))
