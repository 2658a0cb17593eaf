"""The compiled planner: :class:`R3LPlanner`'s loop as one numba kernel, for the classic tasks.

On the classic-control tasks an iteration's arithmetic (a 300-feature posterior
update, 300 cosines, a nearest-node query, one step of a few equations) costs a few
tens of microseconds; the Python planner spends several times that in its calls
between them. :class:`CompiledR3LPlanner` runs whole stretches of iterations inside
:func:`~r3l_torchrl.planning.kernels.grow`, which does what
:meth:`R3LPlanner._iterate` does, step for step, on the same objects: the tree, the
local policy's posterior (:class:`~r3l_torchrl.modules.blr.BLRModel`), the planner's
random generator and the env's state are the Python planner's own, so results,
``state_dict`` and resumption are those of :class:`R3LPlanner`. The kernel returns
to Python for what is rare (growing the arrays, folding a block of rows into the
posterior's exact statistics, its periodic refresh) and at the end of ``run``.

The tree it grows is the Python planner's: the random draws are the same, in the same
order, and the dynamics are the same bits (tested). The posterior's sums are taken in
another order, which moves a float64 action in its last bits, and its rounding to
float32 almost always absorbs that. And a sample equidistant from two nodes that hold
the same state (one node extended twice by the same clipped action) is answered with
the first of them, where the Python planner's k-d tree (past 2048 nodes) may answer
with the other: the same child either way, under another parent. The tests compare the
trees node for node; Table 1's classic cells are the Python planner's run for run.

:func:`compiled_kind` says whether a planner's parts are ones the kernel implements;
:func:`~r3l_torchrl.planning.make_planner` uses this planner where they are
(``PlannerConfig.compiled``, on by default). Where the cost is measured:
``benchmarks/explore_speed.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from r3l_torchrl.envs.classic import (
    AcrobotSparseEnv,
    CartpoleSwingupSparseEnv,
    MountainCarSparseEnv,
    PendulumSparseEnv,
)
from r3l_torchrl.envs.tasks import TaskSpec, get_task
from r3l_torchrl.modules.blr import _BLOCK
from r3l_torchrl.modules.features import RandomFourierFeatures
from r3l_torchrl.modules.local_policy import BLRLocalPolicy, LocalPolicy, RandomLocalPolicy
from r3l_torchrl.planning import kernels as K
from r3l_torchrl.planning.config import PlannerConfig
from r3l_torchrl.planning.kdtree import IncrementalKDIndex
from r3l_torchrl.planning.rrt import PlannerStatus, R3LPlanner
from r3l_torchrl.planning.samplers import GoalAtRest, GoalBiasedSampler, GoalReached, MinReturn, SuccessCriterion

__all__ = ["CompiledR3LPlanner", "compiled_kind"]

# (Any: mypy cannot match a splatted tuple of the kernel's constants against its parameters)
_grow: Any = K.grow

_MAX_CALL = 4096  # iterations per kernel call at most (Ctrl-C is seen between calls)

_KINDS = {
    MountainCarSparseEnv: K.MOUNTAIN_CAR,
    PendulumSparseEnv: K.PENDULUM,
    AcrobotSparseEnv: K.ACROBOT,
    CartpoleSwingupSparseEnv: K.CARTPOLE,
}


def compiled_kind(
    env: Any, task: TaskSpec, local_policy: LocalPolicy, sampler: Any, success: SuccessCriterion, config: PlannerConfig
) -> int | None:
    """The kernel's task kind if it implements every part of this planner, else ``None``.

    It implements: the built-in classic-control envs with their registered tasks
    (dynamics, goal set, reward, goal values), the ``"blr"`` local policy on random
    Fourier features (``"mixed"`` and ``"mean"`` actions) and the ``"random"`` one,
    the goal-biased sampler, success at the goal set (or at rest in it), and the
    paper's planner options (no ``goal_subspace``, ``goal_connect`` or batching).
    """
    inner = getattr(env, "unwrapped", env)
    kind = _KINDS.get(type(inner))
    if kind is None:
        return None
    registered = get_task(inner.task_id)
    if inner.task is not registered or task.goal_values is not registered.goal_values or task.static_dims:
        return None
    if type(local_policy) is BLRLocalPolicy:
        if (
            local_policy.action_mode not in ("mixed", "mean")
            or type(local_policy.features) is not RandomFourierFeatures
        ):
            return None
    elif type(local_policy) is not RandomLocalPolicy:
        return None
    if type(sampler) is not GoalBiasedSampler or type(success) not in (GoalReached, GoalAtRest, MinReturn):
        return None
    if config.goal_subspace or config.goal_connect or config.expand_batch > 1 or config.expand_device is not None:
        return None
    return kind


class CompiledR3LPlanner(R3LPlanner):
    """:class:`R3LPlanner` whose ``run`` executes its iterations in a compiled kernel.

    Takes :class:`R3LPlanner`'s arguments; the parts must be ones :func:`compiled_kind`
    accepts (``ValueError`` otherwise). The nearest-neighbour index is an
    :class:`IncrementalKDIndex`.
    """

    def __init__(
        self,
        env: Any,
        task: TaskSpec,
        local_policy: LocalPolicy,
        sampler: Any,
        *,
        config: PlannerConfig | None = None,
        success: SuccessCriterion | None = None,
        min_move: float = 1e-10,
    ) -> None:
        super().__init__(
            env,
            task,
            local_policy,
            sampler,
            config=config,
            success=success,
            nn_factory=IncrementalKDIndex,
            min_move=min_move,
        )
        kind = compiled_kind(self.env, task, local_policy, sampler, self.success, self.config)
        if kind is None:
            raise ValueError(
                "CompiledR3LPlanner: these parts are not ones its kernel implements (see compiled_kind); use R3LPlanner"
            )
        self._kind = kind
        self._counters = np.zeros(K.N_COUNTERS, dtype=np.int64)
        self._env_snap = np.empty(self.env.snapshot_size)

    # ------------------------------------------------------------------ the kernel's inputs
    def _fixed_inputs(self) -> tuple:
        """What the kernel reads and never changes (the task, the sampler, the policy's constants),
        in :func:`~r3l_torchrl.planning.kernels.grow`'s order."""
        env: Any = self.env
        pi: Any = self.local_policy
        sampler: Any = self.sampler
        task = self.task
        goal_dims = np.asarray(task.goal_dims, dtype=np.int64)
        full = task.state_low.copy()
        full[goal_dims] = task.goal_values(sampler._root, np.random.default_rng(0))
        goal_norm = np.ascontiguousarray(task.normalize(full)[goal_dims], dtype=np.float64)
        scale, offset = task.__dict__["_scale"], task.__dict__["_offset"]  # TaskSpec.normalize's
        success = self.success
        rest_dims = np.asarray(success.dims if isinstance(success, GoalAtRest) else (), dtype=np.int64)
        # (GoalAtRest compares the float32 observation with its bound in float32)
        rest_speed = np.float32(success.max_speed if isinstance(success, GoalAtRest) else 0.0)
        min_return = float(success.threshold) if isinstance(success, MinReturn) else -np.inf
        at_end = bool(success.at_episode_end) if isinstance(success, MinReturn) else False
        if isinstance(pi, BLRLocalPolicy):
            policy = K.POLICY_MIXED if pi.action_mode == "mixed" else K.POLICY_MEAN
            w, feat_scale, beta = np.ascontiguousarray(pi.features.W), float(pi.features._scale), pi.model.beta
            random_prob, refresh_every = pi.random_prob, pi.model.refresh_every
        else:
            policy, w, feat_scale, beta, random_prob, refresh_every = (
                K.POLICY_RANDOM,
                np.zeros((1, 2 * task.state_dim)),
                0.0,
                1.0,
                0.0,
                0,
            )
        own = env.task
        return (
            np.ascontiguousarray(scale),
            np.ascontiguousarray(offset),
            int(own.horizon),
            bool(own.terminate_at_goal),
            float(env._layout._tag),
            float(sampler.p_g),
            goal_dims,
            goal_norm,
            -1.0 if self.steer_step is None else float(self.steer_step),
            float(self.min_move),
            self._action_low,
            self._action_high,
            not isinstance(success, MinReturn),
            rest_dims,
            rest_speed,
            min_return,
            at_end,
            policy,
            float(random_prob),
            np.asarray(pi.low, dtype=np.float64),
            np.asarray(pi.high, dtype=np.float64),
            w,
            feat_scale,
            float(beta),
            int(refresh_every),
        )

    def _posterior(self) -> tuple[np.ndarray, ...]:
        pi = self.local_policy
        if isinstance(pi, BLRLocalPolicy):
            m = pi.model
            return m.cov, m.mu, m._pending_phi, m._pending_y, m._lowrank_g, m._lowrank_c
        empty = np.zeros((1, 1), order="F")
        return empty, empty, np.zeros((_BLOCK, 1)), np.zeros((_BLOCK, 1)), np.zeros((1, 1), order="F"), np.zeros(1)

    # ------------------------------------------------------------------ lifecycle
    def start(self, *, seed: int, start_snapshot: np.ndarray | None = None) -> np.ndarray:
        obs = super().start(seed=seed, start_snapshot=start_snapshot)
        self._fixed = self._fixed_inputs()
        return obs

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if "tree" in state:
            self._fixed = self._fixed_inputs()

    def _advance(self, stop: int) -> None:
        begin = self.timesteps
        pi, tree, index = self.local_policy, self.tree, self.index
        assert tree is not None and isinstance(index, IncrementalKDIndex)
        model = pi.model if isinstance(pi, BLRLocalPolicy) else None
        c = self._counters
        try:
            while self.status is PlannerStatus.RUNNING and self.timesteps < stop:
                c[:] = (
                    self.timesteps,
                    len(tree),
                    self._env_at,
                    0 if model is None else model._n_pending,
                    0 if model is None else model.n_updates,
                    -1,
                    0,
                    0 if model is None else model._n_lowrank,
                )
                cov, mu, pend_phi, pend_y, lr_g, lr_c = self._posterior()
                try:
                    code = _grow(
                        self._kind,
                        min(stop - self.timesteps, _MAX_CALL),
                        self.rng,
                        c,
                        tree.observation,
                        tree.snapshot,
                        tree.action,
                        tree.reward,
                        tree.parent,
                        tree.ret,
                        tree.depth,
                        tree.is_goal,
                        tree.terminated,
                        tree.truncated,
                        self._norm,
                        index._points,
                        index._items,
                        index._left,
                        index._right,
                        index._split,
                        index._lo,
                        index._hi,
                        index._state,
                        index.depth_factor,
                        index._stack,
                        index._bounds,
                        *self._fixed,
                        cov,
                        mu,
                        pend_phi,
                        pend_y,
                        lr_g,
                        lr_c,
                        self._env_snap,
                    )
                finally:  # (a KeyboardInterrupt on the kernel's return still leaves a consistent planner)
                    self._sync(model)
                if code == K.NON_FINITE:
                    raise FloatingPointError(f"{type(pi).__name__} returned a non-finite action")
                if code == K.TREE_FULL:
                    if len(tree) == tree.observation.shape[0]:
                        tree._grow()
                    self._grow_node_arrays(len(tree) + 1)
                    index._reserve(1)
                elif code == K.SOLVED:
                    self.success_nodes.append(int(c[K.C_SUCCESS]))
                    self.status = PlannerStatus.EXACT_SOLUTION
        finally:
            if self.timesteps > begin:  # the env stands where the last step left it, as R3LPlanner's
                self.env.restore_snapshot(self._env_snap.copy())

    def _sync(self, model: Any) -> None:
        """What a kernel call advanced, back into the planner's, the index's and the posterior's counts."""
        c, tree, index = self._counters, self.tree, self.index
        assert tree is not None and isinstance(index, IncrementalKDIndex)
        self.timesteps, tree.n, self._env_at = int(c[K.C_TIMESTEPS]), int(c[K.C_NODES]), int(c[K.C_ENV_AT])
        index._synced()
        if model is not None:
            model._n_pending, model.n_updates = int(c[K.C_PENDING]), int(c[K.C_UPDATES])
            model._n_lowrank = int(c[K.C_LOWRANK])
            if model._n_pending == _BLOCK:
                model._fold_pending()
            if c[K.C_REFRESH]:
                c[K.C_REFRESH] = 0
                model.refresh()
