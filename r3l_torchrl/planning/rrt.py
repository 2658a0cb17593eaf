"""R3L exploration (Algorithm 1 of the paper): a kinodynamic RRT with a learned local policy.

Shaped like OMPL's kinodynamic planners: everything the loop depends on is passed in
(the propagator is the env through its snapshot protocol; the state sampler, the
success criterion, the local policy and the nearest-neighbour index are objects of
their own), and a planner has a fixed lifecycle (``start`` a tree, ``run`` until solved
or out of budget) with a status. Its options are one
:class:`~r3l_torchrl.planning.PlannerConfig`.

One iteration:

1. ``s_rand`` from the state sampler (normalised space; goal-biased with ``p_g``);
2. ``s_near``: the nearest expandable node;
3. the local policy's action to move ``s_near`` by ``steer_step`` toward ``s_rand``
   in normalised space (``steer_step=None`` steers to ``s_rand`` itself; the authors
   used 0.1, the default is 0.3, screened in ``docs/planner.md``);
4. restore ``s_near``'s snapshot (skipped when the simulator already stands there)
   and take one real env step (``env.step_from(snapshot, action)`` where the env has
   it: both in one call): one timestep, whatever comes of it;
5. a transition that does not move the state (``|ds| < min_move``) is discarded; any
   other becomes a node, and trains the local policy on ``([s, s' - s], a)``;
6. stop when the success criterion holds for the new node.

The options beyond Algorithm 1 (``goal_connect``, ``goal_subspace``, ``goal_lookahead``,
``goal_tries``, a local policy that corrects the node's own action) are described,
with where each is measured, in ``docs/planner.md``; ``goal_connect`` is
:class:`~r3l_torchrl.planning.connect.GoalConnectPlanner`.

A node where the env ends the episode (terminated, or truncated at the horizon) is in
the tree but never expanded, so every root-to-node path is a feasible episode.
"""

from __future__ import annotations

import enum
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from r3l_torchrl._threads import single_blas_thread
from r3l_torchrl.envs.base import SparseTaskEnv
from r3l_torchrl.envs.snapshot import SnapshotEnv, check_snapshot, check_snapshot_env, step_from_function
from r3l_torchrl.envs.tasks import TaskSpec
from r3l_torchrl.modules.local_policy import LocalPolicy
from r3l_torchrl.planning.config import DEFAULT_STEER_STEP, PlannerConfig
from r3l_torchrl.planning.goal_index import GoalSubspaceIndex
from r3l_torchrl.planning.nearest import KDTreeIndex, NearestNeighbors
from r3l_torchrl.planning.samplers import GoalReached, StateSampler, SuccessCriterion
from r3l_torchrl.planning.tree import SearchTree

__all__ = ["DEFAULT_STEER_STEP", "PlannerResult", "PlannerStatus", "R3LPlanner"]


def _trusted(snapshot: np.ndarray) -> np.ndarray:
    return snapshot


def _observation_dtype(obs: np.ndarray) -> Any:
    """The tree's observation dtype: the env's own when it is a float type, else float32."""
    return obs.dtype if np.issubdtype(obs.dtype, np.floating) else np.float32


class PlannerStatus(enum.Enum):
    """Where a planner stands (after OMPL's ``PlannerStatus``)."""

    NOT_STARTED = "not started"
    RUNNING = "running"
    EXACT_SOLUTION = "exact solution"
    TIMEOUT = "timeout"  # the budget of timesteps is spent


@dataclass
class PlannerResult:
    """The outcome of one tree.

    Attributes:
        solved: whether the success criterion was met.
        status: the final :class:`PlannerStatus`.
        timesteps: environment steps used (discarded ones included).
        leaf: the chosen successful node (highest return among them), or -1.
        path: node indices from the root to ``leaf`` (empty if unsolved).
        tree: the whole tree.
    """

    solved: bool
    status: PlannerStatus
    timesteps: int
    leaf: int
    path: np.ndarray
    tree: SearchTree = field(repr=False)

    @property
    def trajectory_length(self) -> int:
        return max(len(self.path) - 1, 0)


class R3LPlanner:
    """The R3L exploration planner.

    Args:
        env: the propagator: a gymnasium env (or its ``unwrapped``) implementing
            :class:`~r3l_torchrl.envs.snapshot.SnapshotEnv`, whose ``step`` returns
            ``info["is_goal"]``.
        task: the task's data (bounds, goal set).
        local_policy: ``pi_l``.
        sampler: the state sampler (:class:`~r3l_torchrl.planning.samplers.GoalBiasedSampler`).

    Keyword Args:
        config: the options (:class:`~r3l_torchrl.planning.PlannerConfig`; its
            ``p_g``, ``local_policy``, ``budget`` and ``expand_*`` are the sampler's, the
            policy's, the caller's and the batched planner's: this class reads
            ``steer_step`` and the ``goal_*`` options).
        success: the success criterion (default: the goal set is reached).
        nn_factory: ``dim -> NearestNeighbors`` (default :class:`KDTreeIndex`).
        goal_index: the node choice for goal-biased samples
            (:class:`~r3l_torchrl.planning.GoalSubspaceIndex`; default: built from
            ``config``'s ``goal_subspace``, ``goal_lookahead`` and ``goal_tries`` on
            ``nn_factory``, none without ``goal_subspace``).
        min_move: transitions moving less than this (normalised) are discarded.

    Raises:
        TypeError: the env lacks the snapshot protocol.
        ValueError: the task's state size differs from the env's observation or the
            sampler's.
    """

    def __init__(
        self,
        env: Any,
        task: TaskSpec,
        local_policy: LocalPolicy,
        sampler: StateSampler,
        *,
        config: PlannerConfig | None = None,
        success: SuccessCriterion | None = None,
        nn_factory: Callable[[int], NearestNeighbors] = KDTreeIndex,
        goal_index: GoalSubspaceIndex | None = None,
        min_move: float = 1e-10,
    ) -> None:
        inner = check_snapshot_env(env)
        obs_shape = getattr(getattr(inner, "observation_space", None), "shape", None)
        if obs_shape is not None and obs_shape != (task.state_dim,):
            raise ValueError(
                f"{task.id}: the task's state has {task.state_dim} dimensions, "
                f"the env's observation has shape {obs_shape}"
            )
        config = PlannerConfig() if config is None else config
        if sampler.dim != task.state_dim:
            raise ValueError(f"sampler draws {sampler.dim}-d states, the task's state has {task.state_dim}")
        self.env: SnapshotEnv = inner
        self.task, self.local_policy, self.sampler = task, local_policy, sampler
        self.success = success if success is not None else GoalReached()
        self.config = config
        self.nn_factory, self.steer_step, self.min_move = nn_factory, config.steer_step, min_move
        if goal_index is None and config.goal_subspace and task.goal_dims:
            goal_index = GoalSubspaceIndex(
                task.goal_dims, lookahead=config.goal_lookahead, tries=config.goal_tries, nn_factory=nn_factory
            )
        self.goal_index = goal_index
        self._uses_node_action = local_policy.uses_node_action
        space = inner.action_space
        self._action_low = np.asarray(space.low, dtype=np.float32).reshape(-1)
        self._action_high = np.asarray(space.high, dtype=np.float32).reshape(-1)
        self._action_shape = space.shape
        # Restore and step in one call where the env offers it (SparseTaskEnv.step_from).
        self._step_from = step_from_function(inner)
        # A built-in task's snapshots are checked by its own layout; a user's env's
        # snapshots are checked here, each as the env hands it over.
        self._checked_snapshot = (
            _trusted if isinstance(inner, SparseTaskEnv) else functools.partial(check_snapshot, inner)
        )
        self._handed_snapshot = (
            _trusted if isinstance(inner, SparseTaskEnv) else functools.partial(check_snapshot, inner, handed=True)
        )
        self.status = PlannerStatus.NOT_STARTED
        self.tree: SearchTree | None = None
        self.timesteps = 0
        self.rng = np.random.default_rng(0)

    # ------------------------------------------------------------------ lifecycle
    def start(self, *, seed: int, start_snapshot: np.ndarray | None = None) -> np.ndarray:
        """Starts a new tree at a start state (``env.reset(seed)``, or a snapshot).

        Returns the root's observation. The planner's random stream is seeded from
        ``seed`` too.
        """
        env = self.env
        if start_snapshot is None:
            obs, _ = env.reset(seed=seed)
        else:
            obs = env.restore_snapshot(self._handed_snapshot(start_snapshot))
        self.rng = np.random.default_rng([seed, 0x52334C])  # "R3L"
        self.sampler.set_root(obs.astype(np.float64))
        snapshot = self._checked_snapshot(env.save_snapshot())
        self.tree = SearchTree(
            obs.shape[0], env.snapshot_size, int(np.prod(self._action_shape)), observation_dtype=_observation_dtype(obs)
        )
        root_goal = bool(self.task.is_goal(obs.astype(np.float64)))
        self.tree.add_root(obs, snapshot, is_goal=root_goal)
        self._norm = np.empty((self.tree.observation.shape[0], self.task.state_dim))
        self._norm[0] = self.task.normalize(obs.astype(np.float64))
        self._root_action = self._rest_action()
        self.index = self.nn_factory(self.task.state_dim)
        self.index.add(self._norm[0], 0)
        self._rebuild_goal_index()
        self._env_at = 0
        self.timesteps = 0
        self.success_nodes: list[int] = []
        self.status = PlannerStatus.RUNNING
        return obs

    @property
    def _grown(self) -> SearchTree:
        """The tree, once :meth:`setup` has planted it."""
        if self.tree is None:
            raise RuntimeError("no tree: call setup() first")
        return self.tree

    def _rest_action(self) -> np.ndarray:
        """The root's ``node_action``: the env's ``rest_action()`` at the root, else zeros."""
        rest = getattr(self.env, "rest_action", None)
        size = int(np.prod(self._action_shape))
        if rest is None:
            return np.zeros(size)
        return np.asarray(rest(), dtype=np.float64).reshape(size)

    def _node_actions(self, nodes: np.ndarray | int) -> np.ndarray:
        """The actions that led to ``nodes`` (the root's: :meth:`_rest_action`), float64."""
        if np.ndim(nodes) == 0:
            return self._root_action.copy() if nodes == 0 else self._grown.action[nodes].astype(np.float64)
        actions = self._grown.action[nodes].astype(np.float64)
        actions[np.asarray(nodes) == 0] = self._root_action
        return actions

    def _rebuild_goal_index(self, picks: np.ndarray | None = None) -> None:
        if self.goal_index is None:
            return
        tree = self._grown
        n = len(tree)
        expandable = ~(tree.terminated[:n] | tree.truncated[:n])
        self.goal_index.rebuild(self._norm[:n], tree.parent[:n], expandable, picks)

    @property
    def solved(self) -> bool:
        return self.status is PlannerStatus.EXACT_SOLUTION

    def run(self, max_timesteps: int, *, budget: int | None = None) -> int:
        """Runs iterations until solved, ``max_timesteps`` more timesteps, or ``budget`` in all.

        Returns the number of timesteps this call used.
        """
        if self.status is PlannerStatus.NOT_STARTED:
            raise RuntimeError("call start() before run()")
        if max_timesteps < 0:
            raise ValueError(f"max_timesteps must be >= 0, got {max_timesteps}")
        begin = self.timesteps
        stop = begin + max_timesteps
        if budget is not None:
            stop = min(stop, budget)
        with single_blas_thread():
            self._advance(stop)
        if self.status is PlannerStatus.RUNNING and budget is not None and self.timesteps >= budget:
            self.status = PlannerStatus.TIMEOUT
        return self.timesteps - begin

    def _advance(self, stop: int) -> None:
        """Iterates until solved or ``stop`` timesteps in all (a subclass may run them otherwise)."""
        while self.status is PlannerStatus.RUNNING and self.timesteps < stop:
            self._iterate(stop - self.timesteps)

    def solve(self, budget: int) -> PlannerResult:
        """Runs until solved or ``budget`` timesteps are spent; returns the result."""
        if budget <= 0:
            raise ValueError(f"budget must be a positive number of timesteps, got {budget}")
        self.run(budget - self.timesteps, budget=budget)
        return self.result()

    def result(self) -> PlannerResult:
        tree = self.tree
        if tree is None:
            raise RuntimeError("no tree: call start() first")
        leaf = -1
        if self.success_nodes:
            nodes = np.asarray(self.success_nodes)
            leaf = int(nodes[np.argmax(tree.ret[nodes])])
        path = tree.path(leaf) if leaf >= 0 else np.empty(0, dtype=np.int64)
        return PlannerResult(self.solved, self.status, self.timesteps, leaf, path, tree)

    # ------------------------------------------------------------------ one iteration
    def _target(self, rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        """Steps 1-3 up to the action: ``s_rand``, the nearest node, the steering delta."""
        s_rand = self.sampler.sample(rng)
        goal_dims = self.sampler.last_goal_dims
        subspace = goal_dims if self.goal_index is not None else None
        if subspace is None or self.goal_index is None:
            near = self.index.nearest(s_rand)
        else:
            near = self.goal_index.nearest(s_rand[subspace])
        self._targeted(s_rand, goal_dims, subspace)
        return near, *self._steer(s_rand, near, subspace)

    def _targeted(self, s_rand: np.ndarray, goal_dims: np.ndarray | None, subspace: np.ndarray | None) -> None:
        """Called with each sample once its node is chosen (a hook for extensions)."""

    def _steer(self, s_rand: np.ndarray, near: int, subspace: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """``s_near`` and the steering delta from it toward ``s_rand`` (in ``subspace`` only)."""
        s_near = self._norm[near]
        if subspace is None:
            diff = s_rand - s_near
        else:
            diff = np.zeros_like(s_near)
            diff[subspace] = s_rand[subspace] - s_near[subspace]
        if self.steer_step is not None:
            dist = float(np.sqrt(diff @ diff))
            if dist > 0:
                diff = diff * (self.steer_step / dist)
        return s_near, diff

    def _choose(self, rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        """The node to extend and the steering delta: steps 1-3 (extensions override)."""
        return self._target(rng)

    def _check_actions(self, action: np.ndarray) -> np.ndarray:
        if not np.isfinite(action).all():
            raise FloatingPointError(f"{type(self.local_policy).__name__} returned a non-finite action {action}")
        return np.minimum(np.maximum(action, self._action_low), self._action_high)  # np.clip's values

    def _add_node(
        self,
        near: int,
        obs: np.ndarray,
        snapshot: np.ndarray,
        action: np.ndarray,
        reward: float,
        is_goal: bool,
        terminated: bool,
        truncated: bool,
        s_new: np.ndarray,
    ) -> int:
        """Step 5-6 for a transition that moved: the new node, indexed; success checked."""
        tree = self._grown
        node = tree.add(near, obs, snapshot, action, reward, is_goal, terminated, truncated)
        self._grow_node_arrays(node + 1)
        self._norm[node] = s_new
        episode_end = terminated or truncated
        if not episode_end:
            self.index.add(s_new, node)
            if self.goal_index is not None:
                self.goal_index.add(s_new, self._norm[near], node)
        if self.success(is_goal=is_goal, ret=float(tree.ret[node]), episode_end=episode_end, state=obs):
            self.success_nodes.append(node)
            self.status = PlannerStatus.EXACT_SOLUTION
        return node

    def _grow_node_arrays(self, n: int) -> None:
        """Room for ``n`` nodes in the per-node arrays beside the tree (doubling)."""
        while self._norm.shape[0] < n:
            self._norm = np.concatenate([self._norm, np.empty_like(self._norm)])

    def _iterate(self, max_timesteps: int = 1) -> None:
        rng, task, tree = self.rng, self.task, self._grown
        near, s_near, diff = self._choose(rng)
        kw = {"node_action": self._node_actions(near)} if self._uses_node_action else {}
        action = np.asarray(self.local_policy.act(s_near, diff, rng, **kw), dtype=np.float32).reshape(-1)
        action = self._check_actions(action)
        env = self.env
        action_in = action.reshape(self._action_shape)
        if self._env_at == near:
            obs, reward, terminated, truncated, info = env.step(action_in)
        else:
            obs, reward, terminated, truncated, info = self._step_from(tree.snapshot[near], action_in)
        self.timesteps += 1
        s_new = task.normalize(obs.astype(np.float64))
        moved = s_new - s_near
        if float(moved @ moved) < self.min_move**2:
            self._env_at = -1  # the step counter moved on: the env is at no node
            return
        self.local_policy.update(s_near, moved, action.astype(np.float64), **kw)
        is_goal = info.get("is_goal")
        is_goal = bool(task.is_goal(obs.astype(np.float64)) if is_goal is None else is_goal)
        self._env_at = self._add_node(
            near,
            obs,
            self._checked_snapshot(env.save_snapshot()),
            action,
            reward,
            is_goal,
            terminated,
            truncated,
            s_new,
        )

    # ------------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: tree, index, policy, random state."""
        if self.tree is None:
            return {"status": self.status.value}
        return {
            "status": self.status.value,
            "tree": self.tree.state_dict(),
            "index": self.index.state_dict(),
            "env_at": self._env_at,
            "env_snapshot": self.env.save_snapshot(),
            "timesteps": self.timesteps,
            "success_nodes": list(self.success_nodes),
            "rng": self.rng.bit_generator.state,
            "local_policy": self.local_policy.state_dict(),
            "goal_index": None if self.goal_index is None else self.goal_index.state_dict(len(self.tree)),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.status = PlannerStatus(state["status"])
        if "tree" not in state:
            return
        t = state["tree"]
        self.tree = SearchTree(
            t["observation"].shape[1],
            t["snapshot"].shape[1],
            t["action"].shape[1],
            observation_dtype=t["observation"].dtype,
        )
        self.tree.load_state_dict(t)
        # Derived, as start() and _iterate() derive them: normalised states, sampler root.
        self._norm = np.empty((self.tree.observation.shape[0], self.task.state_dim))
        self._norm[: len(self.tree)] = self.task.normalize(self.tree.observation[: len(self.tree)].astype(np.float64))
        self.sampler.set_root(self.tree.observation[0].astype(np.float64))
        self.env.restore_snapshot(self._handed_snapshot(self.tree.snapshot[0]))
        self._root_action = self._rest_action()
        self.index = self.nn_factory(self.task.state_dim)
        self.index.load_state_dict(state["index"])
        saved_goal = state["goal_index"]
        self._rebuild_goal_index(None if saved_goal is None else saved_goal["picks"])
        self.env.restore_snapshot(self._handed_snapshot(state["env_snapshot"]))
        self._env_at = int(state["env_at"])
        self.timesteps = int(state["timesteps"])
        self.success_nodes = list(state["success_nodes"])
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]
        self.local_policy.load_state_dict(state["local_policy"])
