"""Hindsight demonstrations: the tree's paths as demonstrations for goals it reached.

A tree grown toward one target passes through many other places. On a task whose goal
is part of the state (``TaskSpec.hindsight``: Reacher's target), the shallowest node in
the goal set of another target, with that target written into every state of its path,
is a demonstration for that target: what the planner would have returned had it been
asked for it (the same path; the planner's own rule picks the highest-return goal
leaf, and with -1 per step that is the shallowest). This is hindsight experience
replay's relabelling (Andrychowicz et al., 2017) applied to a planner's tree; it is not
in the R3L paper. On Reacher, 10 runs give 10 demonstrations for 10 targets, and
behaviour cloning on them over-fits those targets; relabelling gives hundreds
(``benchmarks/hindsight.py`` measures what that does to the pretrained policy).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict

from r3l_torchrl.collectors._transitions import tree_transitions
from r3l_torchrl.envs.tasks import TaskSpec
from r3l_torchrl.planning.tree import SearchTree

__all__ = ["HINDSIGHT_KEY", "hindsight_demonstrations", "hindsight_paths", "hindsight_rng"]

# Which demonstration of its run a step belongs to: 0 the planner's own, j >= 1 the j-th relabelled.
HINDSIGHT_KEY = ("collector", "hindsight")
_DRAWS_PER_DEMO = 4  # goals drawn per demonstration wanted (most draws miss a small tree)


def hindsight_rng(run_seed: int) -> np.random.Generator:
    """The goal draws of the run seeded ``run_seed``: a stream of its own, so that relabelling
    leaves the planner's draws as they were, and a saved tree relabels as the collector did."""
    return np.random.default_rng([int(run_seed), 1])


def hindsight_paths(
    tree: SearchTree, task: TaskSpec, n: int, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to ``n`` ``(path, goal)`` pairs: node ids from the root, and the goal they reach.

    Draws ``4 n`` goals from ``task.hindsight.sample`` and keeps, in draw order, the
    first ``n`` that some node other than the root reaches (the task's ``is_goal`` on
    the node's state with the goal written in) and the root does not; each path ends
    at the shallowest such node, so no earlier state of it is in the goal set.

    Raises:
        ValueError: the task has no ``hindsight`` goal, or ``n < 0``.
    """
    spec = task.hindsight
    if spec is None:
        raise ValueError(
            f"{task.id} keeps no goal in its state (TaskSpec.hindsight is None): its paths cannot be relabelled"
        )
    if n < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    if n == 0 or len(tree) < 2:
        return []
    dims = list(spec.dims)
    states = tree.observation[: len(tree)].astype(np.float64)
    depth = tree.depth[: len(tree)]
    out: list[tuple[np.ndarray, np.ndarray]] = []
    for goal in np.asarray(spec.sample(rng, _DRAWS_PER_DEMO * n), dtype=np.float64):
        relabelled = states.copy()
        relabelled[:, dims] = goal.astype(np.float32)  # as the observation will hold it
        hit = np.asarray(task.is_goal(relabelled), dtype=bool)
        if hit[0] or not hit.any():
            continue
        nodes = np.flatnonzero(hit)
        out.append((tree.path(int(nodes[np.argmin(depth[nodes])])), goal))
        if len(out) == n:
            break
    return out


def hindsight_demonstrations(
    tree: SearchTree,
    task: TaskSpec,
    n: int,
    rng: np.random.Generator,
    *,
    relabel_snapshot: Callable[[np.ndarray, np.ndarray], np.ndarray],
    run: int = 0,
) -> list[TensorDict]:
    """Up to ``n`` relabelled demonstrations from ``tree`` (see :func:`hindsight_paths`).

    Each is a TensorDict ``[T]`` with the keys of the planner's own demonstrations:
    observations (both ``observation`` and ``("next", "observation")``) and snapshots
    (``relabel_snapshot(snapshot, goal)``, the env's) carry the goal; ``is_goal``,
    reward, ``terminated`` and ``done`` are the task's for the relabelled states;
    ``("collector", "traj_ids")`` is ``run`` and ``("collector", "hindsight")`` counts
    the demonstrations from 1. Replaying a demonstration's actions from its first
    snapshot reproduces its observations and reaches its goal.

    Args:
        tree: a finished run's tree.
        task: the task (with a ``hindsight`` goal).
        n: demonstrations wanted.
        rng: draws the goals.
        relabel_snapshot: ``(snapshot, goal) -> snapshot``, e.g.
            :meth:`r3l_torchrl.envs.ReacherSparseEnv.relabel_snapshot`.
        run: the run's index, for ``("collector", "traj_ids")``.
    """
    paths = hindsight_paths(tree, task, n, rng)  # (raises for a task without a hindsight goal)
    assert task.hindsight is not None  # (hindsight_paths raised otherwise)
    dims = list(task.hindsight.dims)
    demos = []
    for j, (path, goal) in enumerate(paths, start=1):
        td = tree_transitions(tree, path[:-1], path[1:], run)
        g = torch.as_tensor(goal, dtype=torch.float32)
        td["observation"][:, dims] = g
        td["next", "observation"][:, dims] = g
        snapshots = torch.from_numpy(np.stack([relabel_snapshot(tree.snapshot[i], goal) for i in path]))
        td["snapshot"], td["next", "snapshot"] = snapshots[:-1], snapshots[1:]
        steps = tree.depth[path[1:]]
        in_goal, reward, terminated, truncated = task.outcome(td["next", "observation"].double().numpy(), steps)
        td["next", "is_goal"] = torch.from_numpy(in_goal).unsqueeze(-1)
        td["next", "reward"] = torch.from_numpy(reward.astype(np.float32)).unsqueeze(-1)
        td["next", "terminated"] = torch.from_numpy(terminated).unsqueeze(-1)
        td["next", "truncated"] = torch.from_numpy(truncated).unsqueeze(-1)
        td["next", "done"] = td["next", "terminated"] | td["next", "truncated"]
        td[HINDSIGHT_KEY] = torch.full((len(td),), j, dtype=torch.int64)
        demos.append(td)
    return demos
