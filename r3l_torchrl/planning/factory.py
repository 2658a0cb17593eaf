"""``make_planner``: a planner for a snapshot env with the paper's default parts."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

from r3l_torchrl.envs.tasks import TaskSpec
from r3l_torchrl.modules.local_policy import (
    BLRLocalPolicy,
    LocalPolicy,
    RandomLocalPolicy,
    ResidualBLRLocalPolicy,
)
from r3l_torchrl.planning.rrt import DEFAULT_STEER_STEP, R3LPlanner
from r3l_torchrl.planning.samplers import GoalBiasedSampler, SuccessCriterion

__all__ = ["LOCAL_POLICIES", "LocalPolicyArg", "make_local_policy", "make_planner"]

LocalPolicyArg = Literal["blr", "random", "residual"] | LocalPolicy | Callable[..., LocalPolicy]

#: The local policies by name (``r3l explore --local-policy``).
LOCAL_POLICIES = ("blr", "random", "residual")


def make_local_policy(arg: LocalPolicyArg, task: TaskSpec, action_space: Any, seed: int,
                      **kwargs: Any) -> LocalPolicy:
    """``"blr"`` (the paper's, seeded features), ``"random"``, ``"residual"``
    (:class:`~r3l_torchrl.modules.ResidualBLRLocalPolicy`), an instance, or a factory
    ``(state_dim, action_low, action_high, seed) -> LocalPolicy``. ``kwargs`` go to
    the ``"blr"`` or ``"residual"`` constructor; ``"residual"`` regresses on the task's
    goal dimensions of the delta (all of them for a task without), unless ``kwargs``
    name ``delta_dims`` (``None``: all)."""
    if arg == "blr":
        return BLRLocalPolicy(task.state_dim, action_space.low, action_space.high, seed=seed, **kwargs)
    if arg == "residual":
        kwargs.setdefault("delta_dims", list(task.goal_dims) or None)
        return ResidualBLRLocalPolicy(task.state_dim, action_space.low, action_space.high,
                                      seed=seed, **kwargs)
    if arg == "random":
        return RandomLocalPolicy(action_space.low, action_space.high)
    if isinstance(arg, LocalPolicy):
        return arg
    if callable(arg):
        return arg(task.state_dim, action_space.low, action_space.high, seed)
    raise ValueError(
        f"local_policy must be 'blr', 'random', a LocalPolicy or a factory, got {arg!r}"
    )


def make_planner(env: Any, task: TaskSpec, *, p_g: float = 0.05,
                 local_policy: LocalPolicyArg = "blr", seed: int = 0,
                 steer_step: float | None = DEFAULT_STEER_STEP, success: SuccessCriterion | None = None,
                 local_policy_kwargs: dict[str, Any] | None = None,
                 goal_subspace: bool = False, goal_connect: int = 0, goal_lookahead: float = 0.0,
                 goal_tries: int = 0, expand_batch: int = 1, expand_device: Any = None) -> R3LPlanner:
    """An :class:`R3LPlanner` with a goal-biased sampler and a local policy for ``seed``.

    ``expand_batch > 1`` gives a :class:`~r3l_torchrl.planning.batched.BatchedR3LPlanner`
    (``expand_batch`` nodes per iteration, through the task's batched dynamics on
    ``expand_device``: NumPy for ``None``, else a PyTorch device).

    Examples:
        >>> import gymnasium as gym
        >>> import r3l_torchrl
        >>> from r3l_torchrl.envs import get_task
        >>> env = gym.make("r3l/MountainCarSparse-v0").unwrapped
        >>> planner = make_planner(env, get_task("r3l/MountainCarSparse-v0"), seed=0)
        >>> _ = planner.start(seed=0)
        >>> planner.solve(5000).solved
        True
    """
    if expand_batch < 1:
        raise ValueError(f"expand_batch must be >= 1, got {expand_batch}")
    inner = getattr(env, "unwrapped", env)
    pi = make_local_policy(local_policy, task, inner.action_space, seed, **(local_policy_kwargs or {}))
    parts = dict(success=success, steer_step=steer_step, goal_subspace=goal_subspace,
                 goal_connect=goal_connect, goal_lookahead=goal_lookahead, goal_tries=goal_tries)
    if expand_batch > 1 or expand_device is not None:
        from r3l_torchrl.planning.batched import BatchedR3LPlanner, make_propagator

        return BatchedR3LPlanner(inner, task, pi, GoalBiasedSampler(task, p_g),
                                 batch_size=expand_batch,
                                 propagator=make_propagator(inner, task, expand_device), **parts)
    return R3LPlanner(inner, task, pi, GoalBiasedSampler(task, p_g), **parts)
