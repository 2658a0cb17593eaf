"""The compiled planner: the same dynamics, the same trees, exact resumption, a correct index."""

from __future__ import annotations

import hashlib

import gymnasium as gym
import numpy as np
import pytest
from conftest import CLASSIC_TASKS, replay_demo

import r3l_torchrl  # noqa: F401
from r3l_torchrl.collectors import R3LCollector
from r3l_torchrl.envs import get_task
from r3l_torchrl.envs.classic import acrobot_step, cartpole_swingup_step, mountain_car_step, pendulum_step
from r3l_torchrl.modules.blr import LOWRANK, BLRModel
from r3l_torchrl.modules.features import blr_posterior
from r3l_torchrl.planning import MinReturn, R3LPlanner, make_planner
from r3l_torchrl.planning import kernels as K
from r3l_torchrl.planning.compiled import CompiledR3LPlanner
from r3l_torchrl.planning.kdtree import IncrementalKDIndex
from r3l_torchrl.planning.nearest import BruteForceIndex

MC, PENDULUM, ACROBOT, CARTPOLE = CLASSIC_TASKS
DYNAMICS = {
    MC: (K.MOUNTAIN_CAR, mountain_car_step),
    PENDULUM: (K.PENDULUM, pendulum_step),
    ACROBOT: (K.ACROBOT, acrobot_step),
    CARTPOLE: (K.CARTPOLE, cartpole_swingup_step),
}


def _digest(tree) -> str:
    h = hashlib.sha256()
    for name in ("observation", "snapshot", "action", "reward", "parent", "ret", "is_goal", "terminated", "truncated"):
        h.update(np.ascontiguousarray(getattr(tree, name)[: len(tree)]).tobytes())
    return h.hexdigest()


def _planner(task_id, *, seed=0, compiled=True, **options):
    planner = make_planner(gym.make(task_id).unwrapped, get_task(task_id), seed=seed, compiled=compiled, **options)
    planner.start(seed=seed)
    return planner


@pytest.mark.parametrize("task_id", CLASSIC_TASKS)
def test_kernel_dynamics_and_outcome_are_the_envs_bits(task_id):
    kind, step = DYNAMICS[task_id]
    task = get_task(task_id)
    rng = np.random.default_rng(0)
    # states across (and beyond) the bounds, actions beyond the action bounds
    states = rng.uniform(1.3 * task.state_low, 1.3 * task.state_high, (3000, task.state_dim))
    actions = rng.uniform(-2.5, 2.5, 3000)
    out = np.empty(task.state_dim)
    for s, a in zip(states, actions, strict=True):
        K.task_step(kind, s, float(a), out)
        want = np.array(step(tuple(s.tolist()), (float(a),)))
        np.testing.assert_array_equal(out, want)
        obs64 = out.astype(np.float32).astype(np.float64)
        in_goal, reward = K.task_outcome(kind, obs64)
        assert in_goal == bool(task.is_goal(obs64))
        assert reward == float(task.reward(obs64, in_goal))


@pytest.mark.parametrize("task_id", CLASSIC_TASKS)
@pytest.mark.parametrize("local_policy", ["blr", "random"])
def test_compiled_planner_grows_the_python_planners_tree(task_id, local_policy):
    # Below 2048 nodes the Python planner's index scans all its points, so both break
    # ties between equidistant nodes alike (the lowest node); everything else is the
    # same draws, the same dynamics and, rounded to float32, the same actions.
    trees = []
    for compiled in (False, True):
        p = _planner(task_id, seed=3, compiled=compiled, local_policy=local_policy)
        assert isinstance(p, CompiledR3LPlanner) is compiled
        result = p.solve(1500)
        trees.append((_digest(result.tree), result.solved, result.timesteps, p.rng.bit_generator.state))
    assert trees[0] == trees[1]


@pytest.mark.parametrize(
    "options",
    [{"goal_at_rest": 0.5}, {"steer_step": None, "p_g": 0.0}, {"local_policy_kwargs": {"action_mode": "mean"}}],
)
def test_compiled_planner_matches_the_python_planner_with_options(options):
    trees = []
    for compiled in (False, True):
        result = _planner(PENDULUM, seed=1, compiled=compiled, **options).solve(1500)
        trees.append((_digest(result.tree), result.solved, result.leaf))
    assert trees[0] == trees[1]


def test_make_planner_compiles_only_what_its_kernel_implements():
    assert isinstance(_planner(MC), CompiledR3LPlanner)
    assert isinstance(_planner(MC, success=MinReturn(-50.0)), CompiledR3LPlanner)
    for task_id, options in [
        (MC, {"compiled": False}),
        (MC, {"goal_connect": 3}),
        (MC, {"local_policy": "residual"}),
        (MC, {"expand_batch": 4}),
        (MC, {"local_policy_kwargs": {"action_mode": "sample"}}),
        ("r3l/ReacherSparse-v0", {}),
    ]:
        planner = _planner(task_id, **options)
        assert not isinstance(planner, CompiledR3LPlanner), (task_id, options)
        assert isinstance(planner, R3LPlanner)


def test_resumed_compiled_planner_grows_the_uninterrupted_tree():
    # Split mid-block: posterior updates deferred (not a multiple of LOWRANK) and rows
    # pending for the exact statistics; the run passes folds (512) and a refresh (1000).
    budget, split = 2600, 1237
    options = {"local_policy_kwargs": {"refresh_every": 1000}, "success": MinReturn(float("inf"))}
    whole = _planner(ACROBOT, seed=2, **options)
    whole.run(budget)
    first = _planner(ACROBOT, seed=2, **options)
    first.run(split)
    model = first.local_policy.model
    assert model.n_updates % LOWRANK and model._n_lowrank and model._n_pending
    state = first.state_dict()
    resumed = _planner(ACROBOT, seed=9, **options)
    resumed.load_state_dict(state)
    resumed.run(budget - split)
    assert _digest(resumed.tree) == _digest(whole.tree)
    assert resumed.rng.bit_generator.state == whole.rng.bit_generator.state
    np.testing.assert_array_equal(resumed.local_policy.model.mu, whole.local_policy.model.mu)
    np.testing.assert_array_equal(resumed.env.save_snapshot(), whole.env.save_snapshot())


def test_compiled_planner_does_not_depend_on_how_run_is_called():
    whole = _planner(CARTPOLE, seed=4, success=MinReturn(float("inf")))
    whole.run(1800)
    pieces = _planner(CARTPOLE, seed=4, success=MinReturn(float("inf")))
    for chunk in (1, 7, 300, 511, 981):
        pieces.run(chunk)
    assert pieces.timesteps == whole.timesteps == 1800
    assert _digest(pieces.tree) == _digest(whole.tree)
    np.testing.assert_array_equal(pieces.local_policy.model.covariance(), whole.local_policy.model.covariance())


def test_kernel_posterior_is_the_closed_form():
    # blr_update with deferred rank-1 terms against the batch posterior's closed form.
    rng = np.random.default_rng(0)
    d, k, n = 40, 2, 3 * LOWRANK + 3
    phi, y = rng.normal(size=(n, d)) / np.sqrt(d), rng.normal(size=(n, k))
    model = BLRModel(d, k, prior_precision=0.5, noise_precision=2.0)
    g = np.empty(d)
    for i in range(n):
        model._n_lowrank = K.blr_update(
            model.cov, model.mu, phi[i], y[i], model.beta, g, model._lowrank_g, model._lowrank_c, model._n_lowrank
        )
    assert model._n_lowrank == n % LOWRANK
    mean, cov = blr_posterior(phi, y, 0.5, 2.0)
    np.testing.assert_allclose(model.mu, mean, atol=1e-10)
    np.testing.assert_allclose(model.covariance(), cov, atol=1e-10)
    assert model._n_lowrank == 0  # covariance() applied the deferred terms


@pytest.mark.parametrize("depth_factor", [3.0, 0.1])  # 0.1: rebuilt at almost every insertion
def test_incremental_kd_index_is_exact_and_breaks_ties_by_the_first_added(depth_factor):
    rng = np.random.default_rng(1)
    pts = np.round(rng.uniform(-1, 1, (1500, 3)), 1)  # a coarse grid: many equal points
    pts[700:760] = pts[5]  # and a run of one point repeated
    index, brute = IncrementalKDIndex(3, capacity=16, depth_factor=depth_factor), BruteForceIndex(3)
    for i, p in enumerate(pts):
        index.add(p, i)
        brute.add(p, i)
    queries = np.concatenate([rng.uniform(-1.5, 1.5, (300, 3)), pts[rng.integers(0, 1500, 100)]])
    for q in queries:
        d2 = ((pts - q) ** 2).sum(axis=1)
        assert index.nearest(q) == int(np.flatnonzero(d2 == d2.min())[0])
    copy = IncrementalKDIndex(3)
    copy.load_state_dict(index.state_dict())
    assert [copy.nearest(q) for q in queries] == [index.nearest(q) for q in queries]
    assert index.depth <= 3.0 * np.log2(1500) + 8


@pytest.mark.parametrize("task_id", [ACROBOT, CARTPOLE])
def test_compiled_planners_demonstrations_replay_exactly(task_id):
    collector = R3LCollector(task_id, n_demos=2, budget=50_000, seed=0, frames_per_batch=100_000)
    demos = collector.collect()  # (the collector's planners are compiled: make_planner's default)
    assert len(demos) == 2
    for demo in demos:
        replay_demo(demo, task_id)
        assert bool(demo["next", "is_goal"][-1])


def test_a_non_finite_action_is_an_error():
    planner = _planner(MC, local_policy_kwargs={"random_prob": 0.0})
    planner.local_policy.model.mu[:] = np.nan
    with pytest.raises(FloatingPointError, match="non-finite"):
        planner.run(10)
