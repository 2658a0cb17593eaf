"""Task data a planner can read: bounds, goal predicate, goal sampler, horizon.

Every sparse task of this package is described by one :class:`TaskSpec`. The env, the
planner, the demonstrations and the RL pipeline all read the same object, so there is
one definition of each task (the authors' code had two that disagreed).

Predicates and samplers are module-level functions (picklable, so specs travel to
worker processes) working on the env's own observation vector, batched over any
leading dimensions.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["HindsightGoal", "TaskSpec", "TASKS", "get_task", "register_task"]

GoalPredicate = Callable[[np.ndarray], np.ndarray]
GoalValues = Callable[[np.ndarray, np.random.Generator], np.ndarray]
# (in_goal: an array of bools, or one bool for one state; a constant reward may be a float)
RewardFn = Callable[[np.ndarray, Any], np.ndarray | float]
GoalDraw = Callable[[np.random.Generator, int], np.ndarray]


@dataclass(frozen=True)
class HindsightGoal:
    """Where a task keeps its desired goal in the state, for hindsight relabelling.

    A task whose goal is part of the state (Reacher's target) can take any path of a
    tree as a demonstration for a goal that path reached without aiming at it: write
    the goal into every state of the path (Andrychowicz et al.'s hindsight experience
    replay, applied to the planner's tree; see
    :func:`r3l_torchrl.collectors.hindsight_demonstrations`).

    Args:
        dims: the state dimensions holding the desired goal; they must be static (no
            action moves them) and the task's ``is_goal`` must read them.
        sample: ``(rng, n) -> goals [n, len(dims)]``, desired goals drawn from the
            task's start distribution.
    """

    dims: tuple[int, ...]
    sample: GoalDraw


@dataclass(frozen=True)
class TaskSpec:
    """The planner-readable definition of a sparse task.

    Args:
        id: the gymnasium id, e.g. ``"r3l/MountainCarSparse-v0"``.
        horizon: episode length; the env truncates at this many steps.
        state_names: one name per observation dimension.
        state_low: lower sampling bound per dimension (Assumption 1 of the paper).
        state_high: upper sampling bound per dimension; together with ``state_low``
            these cover what the agent can actually reach, and define the normalised
            space ``[-1, 1]^d`` the planner works in.
        goal_dims: the dimensions a goal-biased sample overwrites.
        goal_values: ``(state, rng) -> values`` for ``goal_dims`` (shape
            ``[len(goal_dims)]``), given a state of the episode (its root, say; goals
            that are part of the state, like Reacher's target, are read from it).
        is_goal: ``states [..., d] -> bool [...]``, the goal set.
        terminate_at_goal: whether reaching the goal ends the episode.
        reward: ``(states [..., d], in_goal [...]) -> reward [...]``.
        static_dims: dimensions that stay constant within an episode (a target or goal
            that is part of the state); samplers copy them from the tree's root
            instead of drawing them, since no action can move them.
        goal_text: the goal set in words, for the task table.
        reward_text: the reward in words, for the task table.
        hindsight: where the desired goal lives in the state, for tasks that can relabel
            paths with the goal they reached (``None``: the task cannot).
        velocity_dims: the dimensions that are velocities (for
            :class:`~r3l_torchrl.planning.GoalAtRest`; empty: none named).
        discount: the RL discount ``r3l train`` uses by default (the paper's per task).
        hidden_sizes: the policy's hidden layers by default (the paper's per task; the
            DDPG critic takes the same sizes).
        activation: the policy's activation by default, ``"tanh"`` or ``"relu"``.
    """

    id: str
    horizon: int
    state_names: tuple[str, ...]
    state_low: np.ndarray
    state_high: np.ndarray
    goal_dims: tuple[int, ...]
    goal_values: GoalValues
    is_goal: GoalPredicate
    terminate_at_goal: bool
    reward: RewardFn
    static_dims: tuple[int, ...] = ()
    goal_text: str = ""
    reward_text: str = ""
    hindsight: HindsightGoal | None = None
    velocity_dims: tuple[int, ...] = ()
    discount: float = 0.99
    hidden_sizes: tuple[int, ...] = (32, 32)
    activation: str = "tanh"

    def __post_init__(self) -> None:
        d = len(self.state_names)
        low = np.asarray(self.state_low, dtype=np.float64)
        high = np.asarray(self.state_high, dtype=np.float64)
        if low.shape != (d,) or high.shape != (d,):
            raise ValueError(f"{self.id}: bounds must have shape ({d},), got {low.shape} and {high.shape}")
        if not np.all(high > low):
            bad = [self.state_names[i] for i in np.flatnonzero(~(high > low))]
            raise ValueError(f"{self.id}: state_high must exceed state_low; not so for {bad}")
        if any(not 0 <= i < d for i in self.goal_dims):
            raise ValueError(f"{self.id}: goal_dims {self.goal_dims} outside 0..{d - 1}")
        if any(not 0 <= i < d for i in self.static_dims):
            raise ValueError(f"{self.id}: static_dims {self.static_dims} outside 0..{d - 1}")
        if any(not 0 <= i < d for i in self.velocity_dims):
            raise ValueError(f"{self.id}: velocity_dims {self.velocity_dims} outside 0..{d - 1}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"{self.id}: discount must be in (0, 1], got {self.discount}")
        if not self.hidden_sizes or any(int(h) != h or h <= 0 for h in self.hidden_sizes):
            raise ValueError(f"{self.id}: hidden_sizes must be positive integers, got {self.hidden_sizes}")
        if self.activation not in ("tanh", "relu"):
            raise ValueError(f"{self.id}: activation must be 'tanh' or 'relu', got {self.activation!r}")
        if set(self.static_dims) & set(self.goal_dims):
            raise ValueError(f"{self.id}: a dimension cannot be both a goal and a static dimension")
        if self.hindsight is not None and not set(self.hindsight.dims) <= set(self.static_dims):
            raise ValueError(
                f"{self.id}: hindsight.dims {self.hindsight.dims} must be static dimensions "
                f"(static_dims {self.static_dims})"
            )
        object.__setattr__(self, "state_low", low)
        object.__setattr__(self, "state_high", high)
        object.__setattr__(self, "_scale", 2.0 / (high - low))
        object.__setattr__(self, "_offset", -1.0 - 2.0 * low / (high - low))

    @classmethod
    def from_env(
        cls,
        env: Any,
        *,
        is_goal: GoalPredicate | None = None,
        goal_dims: tuple[int, ...] | None = None,
        goal_values: GoalValues | None = None,
        **fields: Any,
    ) -> TaskSpec:
        """A task for a gymnasium env, with what the env already says filled in.

        From the env: ``state_low``/``state_high`` (its observation space, where finite),
        ``horizon`` (its ``spec.max_episode_steps`` or ``max_episode_steps``), ``id``
        (its ``spec.id``, else its class name), ``state_names`` (``x0``, ``x1``, ...).
        Defaults: ``reward`` -1 per step, ``terminate_at_goal=True``. What only the user
        knows: ``is_goal`` (``states [..., d] -> bool [...]``), ``goal_dims`` and
        ``goal_values`` (``(state, rng) -> values``); ``fields`` set any other
        :class:`TaskSpec` field, or override a derived one.

        Raises:
            ValueError: naming every piece that is missing and could not be derived.

        Examples:
            >>> import gymnasium as gym, numpy as np
            >>> env = gym.make("MountainCarContinuous-v0")
            >>> spec = TaskSpec.from_env(env, is_goal=lambda s: s[..., 0] >= 0.45, goal_dims=(0,),
            ...                          goal_values=lambda s, rng: np.array([0.5]))
            >>> spec.horizon, spec.state_names, spec.state_high.tolist()
            (999, ('x0', 'x1'), [0.6000000238418579, 0.07000000029802322])
        """
        space = getattr(env, "observation_space", None)
        shape = getattr(space, "shape", None)
        d = int(shape[0]) if shape is not None and len(shape) == 1 else None
        derived: dict[str, Any] = {"reward": sparse_reward, "terminate_at_goal": True}
        if d is not None:
            derived["state_names"] = tuple(f"x{i}" for i in range(d))
            assert space is not None  # (it has a shape)
            low, high = np.asarray(space.low, dtype=np.float64), np.asarray(space.high, dtype=np.float64)
            if np.isfinite(low).all() and np.isfinite(high).all():
                derived["state_low"], derived["state_high"] = low, high
        spec = getattr(env, "spec", None)
        horizon = getattr(spec, "max_episode_steps", None) or getattr(env, "max_episode_steps", None)
        if horizon:
            derived["horizon"] = int(horizon)
        derived["id"] = getattr(spec, "id", None) or type(getattr(env, "unwrapped", env)).__name__
        given = {"is_goal": is_goal, "goal_dims": goal_dims, "goal_values": goal_values}
        values = {**derived, **{k: v for k, v in given.items() if v is not None}, **fields}
        required = [f.name for f in dataclasses.fields(cls) if f.default is dataclasses.MISSING]
        missing = [name for name in required if name not in values]
        if missing:
            why = {
                "state_low": "the observation space is not finite",
                "state_high": "the observation space is not finite",
                "horizon": "the env has no max_episode_steps",
                "state_names": "the observation is not 1-d",
                "is_goal": "only you know the goal set",
                "goal_dims": "the dimensions a goal sample sets",
                "goal_values": "(state, rng) -> values for goal_dims",
            }
            raise ValueError(
                f"TaskSpec.from_env({values['id']}): pass "
                + "; ".join(f"{name} ({why.get(name, 'required')})" for name in missing)
            )
        values["goal_dims"] = tuple(values["goal_dims"])
        return cls(**values)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    def normalize(self, states: np.ndarray) -> np.ndarray:
        """Maps states to the planner's ``[-1, 1]`` space (linear in the bounds)."""
        scale, offset = self.__dict__["_scale"], self.__dict__["_offset"]  # (set in __post_init__)
        return states * scale + offset

    def outcome(self, states: np.ndarray, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """What a step into ``states [B, d]`` (``float64`` of the ``float32`` observation)
        after ``steps [B]`` steps of the episode means: ``(in_goal, reward, terminated,
        truncated)``, each ``[B]`` (the batched form of the single env's ``step``)."""
        in_goal = np.asarray(self.is_goal(states), dtype=bool)
        reward = np.broadcast_to(np.asarray(self.reward(states, in_goal), dtype=np.float64), in_goal.shape).copy()
        terminated = in_goal & self.terminate_at_goal
        truncated = ~terminated & (np.asarray(steps) >= self.horizon)
        return in_goal, reward, terminated, truncated

    def denormalize(self, states: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`normalize`."""
        return self.state_low + (states + 1.0) * 0.5 * (self.state_high - self.state_low)


def sparse_reward(states: np.ndarray, in_goal: np.ndarray) -> np.ndarray | float:
    """-1 per step, whatever the state (a float for one state)."""
    shape = getattr(in_goal, "shape", ())
    return np.full(shape, -1.0) if shape else -1.0


TASKS: dict[str, TaskSpec] = {}


def register_task(spec: TaskSpec) -> TaskSpec:
    TASKS[spec.id] = spec
    return spec


def get_task(task_id: str) -> TaskSpec:
    """The :class:`TaskSpec` of a registered task id.

    Raises:
        ValueError: the id is not one of this package's tasks.
    """
    if task_id not in TASKS:
        _load_builtin_tasks(task_id)
    try:
        return TASKS[task_id]
    except KeyError:
        raise ValueError(f"unknown task {task_id!r}; known tasks: {', '.join(sorted(TASKS))}") from None


def _load_builtin_tasks(task_id: str) -> None:
    """Imports the module that defines a built-in task (every one for an unknown id, so
    that the error lists them); defining registers its TaskSpec."""
    import importlib

    from r3l_torchrl.envs.registration import ENTRY_POINTS

    wanted = [ENTRY_POINTS[task_id]] if task_id in ENTRY_POINTS else list(ENTRY_POINTS.values())
    for module in dict.fromkeys(entry.split(":")[0] for entry in wanted):
        importlib.import_module(module)
