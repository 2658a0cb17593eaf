"""Batched tree expansion: ``B`` nodes per iteration through a vectorised simulator.

One iteration of :class:`BatchedR3LPlanner` draws ``B`` targets, finds ``B`` nearest
nodes, asks the local policy for ``B`` actions in one evaluation, steps the ``B``
snapshots at once through a :class:`BatchPropagator`, and updates the local policy
with the ``B`` transitions in one rank-``B`` update. Nodes added in an iteration are
candidates from the next one on (the price of batching: with ``B`` large the tree is
grown from a staler picture of itself; ``benchmarks/scaling.py`` measures it).

Propagators:

* :class:`ClassicBatchPropagator`: the classic-control tasks, stepped by the very
  dynamics functions the gymnasium tasks step, on NumPy arrays or on PyTorch tensors
  on any device (a GPU when there is one);
* :class:`EnvPropagator`: any snapshot env (MuJoCo included), restored and stepped
  row after row (through the env's ``step_from_batch`` or ``step_from`` where it has
  them): no faster simulation, but the planner's own work is batched.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from r3l_torchrl.envs.snapshot import check_snapshot_env, step_from_function, task_tag
from r3l_torchrl.envs.tasks import TaskSpec, get_task
from r3l_torchrl.planning.config import PlannerConfig
from r3l_torchrl.planning.nearest import KDForestIndex
from r3l_torchrl.planning.rrt import PlannerStatus, R3LPlanner

__all__ = [
    "BatchPropagator",
    "BatchedR3LPlanner",
    "ClassicBatchPropagator",
    "EnvPropagator",
    "Propagation",
    "make_propagator",
]


@dataclass
class Propagation:
    """``B`` transitions: what ``env.step`` returns, row by row, and the new snapshots."""

    observation: np.ndarray  # [B, d] float32
    reward: np.ndarray  # [B] float64
    terminated: np.ndarray  # [B] bool
    truncated: np.ndarray  # [B] bool
    is_goal: np.ndarray  # [B] bool
    snapshot: np.ndarray  # [B, snapshot_size] float64


class BatchPropagator:
    """Steps ``B`` snapshots by ``B`` actions: ``propagate(snapshots, actions)``.

    Row ``i`` of the result equals restoring ``snapshots[i]`` in the task's env and
    stepping ``actions[i]``.
    """

    snapshot_size: int

    def propagate(self, snapshots: np.ndarray, actions: np.ndarray) -> Propagation:
        raise NotImplementedError


class EnvPropagator(BatchPropagator):
    """Any snapshot env, one row after another (restore, step, save).

    Through the env's ``step_from_batch`` where it has one
    (:meth:`r3l_torchrl.envs.SparseTaskEnv.step_from_batch`: the same rows, with the
    per-step bookkeeping done once on the batch), else row by row.
    """

    def __init__(self, env: Any) -> None:
        self.env = check_snapshot_env(env)
        self.snapshot_size = self.env.snapshot_size
        self._action_shape = self.env.action_space.shape
        self._step_from = step_from_function(self.env)
        self._step_from_batch = getattr(self.env, "step_from_batch", None)

    def propagate(self, snapshots: np.ndarray, actions: np.ndarray) -> Propagation:
        if self._step_from_batch is not None:
            return Propagation(*self._step_from_batch(snapshots, actions))
        env, n = self.env, len(snapshots)
        obs = np.empty((n, *env.observation_space.shape), dtype=env.observation_space.dtype)
        reward, flags = np.empty(n), np.zeros((3, n), dtype=bool)
        out = np.empty((n, self.snapshot_size))
        for i in range(n):
            obs[i], reward[i], flags[0, i], flags[1, i], info = self._step_from(
                snapshots[i], actions[i].reshape(self._action_shape)
            )
            flags[2, i] = info["is_goal"]
            out[i] = env.save_snapshot()
        return Propagation(obs, reward, flags[0], flags[1], flags[2], out)


class ClassicBatchPropagator(BatchPropagator):
    """The classic-control tasks, ``B`` rows by one call of their dynamics function.

    Args:
        task_id: a classic-control task (see ``r3l_torchrl.envs.BATCHED_TASKS``).
        device: ``None`` for NumPy (fastest on a CPU), or a PyTorch device (``"cuda"``)
            for the dynamics; goal test and reward stay in NumPy on the ``float32``
            observation, as in the single env.
    """

    def __init__(self, task_id: str, device: Any = None) -> None:
        from r3l_torchrl.envs.batched import _CLASSES

        if task_id not in _CLASSES:
            raise ValueError(f"no batched dynamics for {task_id!r}; batched tasks: {', '.join(_CLASSES)}")
        self.task: TaskSpec = get_task(task_id)
        self._cls = _CLASSES[task_id]
        single = self._cls()
        self.snapshot_size = single.snapshot_size
        self._low = single.action_space.low.astype(np.float64)
        self._high = single.action_space.high.astype(np.float64)
        self.device = device
        self._tag = task_tag(task_id)

    def propagate(self, snapshots: np.ndarray, actions: np.ndarray) -> Propagation:
        snapshots = np.asarray(snapshots, dtype=np.float64)
        if snapshots.ndim != 2 or snapshots.shape[1] != self.snapshot_size:
            raise ValueError(
                f"{self.task.id}: expected snapshots [B, {self.snapshot_size}], got shape {snapshots.shape}"
            )
        if not np.all(snapshots[:, 0] == self._tag):
            raise ValueError(f"{self.task.id}: snapshots of another task")
        action = np.asarray(actions, dtype=np.float64).reshape(len(snapshots), -1)
        action = action.clip(self._low, self._high)
        state = snapshots[:, 2:]
        if self.device is None:
            new = self._cls.dynamics(state, action)
        else:
            import torch

            t = lambda x: torch.as_tensor(x, dtype=torch.float64, device=self.device)  # noqa: E731
            new = self._cls.dynamics(t(state), t(action)).cpu().numpy()
        steps = snapshots[:, 1] + 1
        obs = new.astype(np.float32)
        in_goal, reward, terminated, truncated = self.task.outcome(obs.astype(np.float64), steps)
        out = np.empty_like(snapshots)
        out[:, 0], out[:, 1], out[:, 2:] = self._tag, steps, new
        return Propagation(obs, reward, terminated, truncated, in_goal, out)


def make_propagator(env: Any, task: TaskSpec, device: Any = None) -> BatchPropagator:
    """The batched dynamics for a classic-control task, else :class:`EnvPropagator`."""
    from r3l_torchrl.envs.batched import BATCHED_TASKS

    if task.id in BATCHED_TASKS:
        return ClassicBatchPropagator(task.id, device=device)
    if device is not None:
        raise ValueError(f"{task.id} has no batched dynamics to run on {device!r}")
    return EnvPropagator(env)


class BatchedR3LPlanner(R3LPlanner):
    """:class:`R3LPlanner` expanding ``batch_size`` nodes per iteration.

    Args (beyond :class:`R3LPlanner`'s):
        batch_size: ``B``, nodes expanded per iteration (the last iteration of a
            budget takes fewer, so the budget is never exceeded).
        propagator: steps the ``B`` snapshots (default :func:`make_propagator`).
        nn_factory: as :class:`R3LPlanner`'s, but by default a
            :class:`~r3l_torchrl.planning.nearest.KDForestIndex` (built for batches of
            queries).

    With ``B = 1`` it grows the same kind of tree as :class:`R3LPlanner`, but not
    the same tree (the random stream is drawn in another order).
    """

    def __init__(
        self,
        env: Any,
        task: TaskSpec,
        local_policy: Any,
        sampler: Any,
        *,
        batch_size: int,
        propagator: BatchPropagator | None = None,
        **kwargs: Any,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        kwargs.setdefault("nn_factory", KDForestIndex)
        config = kwargs.get("config") or PlannerConfig()
        if config.goal_connect:
            raise ValueError("goal_connect needs the serial planner: one extension at a time (expand_batch = 1)")
        if config.goal_tries:
            raise ValueError(
                "goal_tries needs the serial planner (expand_batch = 1): the "
                "batched planner's KDForestIndex cannot remove nodes"
            )
        super().__init__(env, task, local_policy, sampler, **kwargs)
        self.batch_size = int(batch_size)
        self.propagator = propagator if propagator is not None else make_propagator(self.env, task)
        if self.propagator.snapshot_size != self.env.snapshot_size:
            raise ValueError(
                f"the propagator's snapshots hold {self.propagator.snapshot_size} "
                f"values, the env's {self.env.snapshot_size}"
            )

    def _targets(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`R3LPlanner._target` for ``n`` rows, vectorised."""
        if self.goal_index is not None:  # per-row goal dimensions: one row at a time
            rows = [self._target(rng) for _ in range(n)]
            return (
                np.array([r[0] for r in rows], dtype=np.int64),
                np.stack([r[1] for r in rows]),
                np.stack([r[2] for r in rows]),
            )
        s_rand = self.sampler.sample_batch(rng, n)
        near = self.index.nearest_batch(s_rand)
        s_near = self._norm[near]
        diff = s_rand - s_near
        if self.steer_step is not None:
            dist = np.sqrt(np.einsum("bi,bi->b", diff, diff))
            scale = np.divide(self.steer_step, dist, out=np.ones_like(dist), where=dist > 0)
            diff = diff * scale[:, None]
        return near, s_near, diff

    def _iterate(self, max_timesteps: int = 1) -> None:
        n = min(self.batch_size, max_timesteps)
        rng, task, tree = self.rng, self.task, self._grown
        near, s_near, diff = self._targets(rng, n)
        kw = {"node_actions": self._node_actions(near)} if self._uses_node_action else {}
        actions = self._check_actions(
            np.asarray(self.local_policy.act_batch(s_near, diff, rng, **kw), dtype=np.float32).reshape(n, -1)
        )
        step = self.propagator.propagate(tree.snapshot[near], actions)
        self.timesteps += n
        self._env_at = -1  # the propagator, not the env, took these steps
        s_new = task.normalize(step.observation.astype(np.float64))
        moved = s_new - s_near
        keep = np.flatnonzero(np.einsum("bi,bi->b", moved, moved) >= self.min_move**2)
        if not keep.size:
            return
        if kw:
            kw = {"node_actions": kw["node_actions"][keep]}
        self.local_policy.update_batch(s_near[keep], moved[keep], actions[keep].astype(np.float64), **kw)
        nodes = tree.add_batch(
            near[keep],
            step.observation[keep],
            step.snapshot[keep],
            actions[keep],
            step.reward[keep],
            step.is_goal[keep],
            step.terminated[keep],
            step.truncated[keep],
        )
        self._grow_node_arrays(len(tree))
        self._norm[nodes] = s_new[keep]
        ends = step.terminated[keep] | step.truncated[keep]
        self.index.add_batch(s_new[keep][~ends], nodes[~ends])
        if self.goal_index is not None:
            self.goal_index.add_batch(s_new[keep][~ends], s_near[keep][~ends], nodes[~ends])
        for node, is_goal, end, state in zip(nodes, step.is_goal[keep], ends, step.observation[keep], strict=True):
            if self.success(is_goal=bool(is_goal), ret=float(tree.ret[node]), episode_end=bool(end), state=state):
                self.success_nodes.append(int(node))
                self.status = PlannerStatus.EXACT_SOLUTION
