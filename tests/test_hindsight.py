"""Hindsight demonstrations: tree paths relabelled with the goals they reached (Reacher)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import replay_demo
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from r3l_torchrl.collectors import (
    HINDSIGHT_KEY,
    R3LCollector,
    collect_demonstrations,
    hindsight_paths,
)
from r3l_torchrl.envs import get_task
from r3l_torchrl.train import TrainConfig

REACHER = "r3l/ReacherSparse-v0"


@pytest.fixture(scope="module")
def reacher_runs():
    trees = {}
    c = R3LCollector(
        REACHER,
        frames_per_batch=2000,
        n_demos=2,
        budget=20_000,
        seed=0,
        hindsight=8,
        run_hook=lambda s, tree, d: trees.setdefault(s.run, tree),
    )
    c.collect()
    return c, trees


def test_relabelled_demonstrations_replay_exactly_and_reach_their_goal(reacher_runs):
    c, trees = reacher_runs
    demos = c.hindsight_demonstrations
    assert len(demos) > len(c.demonstrations)  # relabelling is where the extra demonstrations come from
    for demo in demos:
        goal = demo["observation"][0, 2:4]
        assert float(goal.norm()) <= 0.2  # a target the task's own reset could draw
        for key in ("observation", ("next", "observation")):
            assert torch.equal(demo[key][:, 2:4], goal.expand(len(demo), 2))
        is_goal = demo["next", "is_goal"].squeeze(-1)
        assert bool(is_goal[-1]) and not bool(is_goal[:-1].any())  # cut at its first goal state
        assert bool(demo["next", "terminated"][-1]) and bool(demo["next", "done"][-1])
        replay_demo(demo, REACHER)  # observations, rewards and flags, from its first snapshot


def test_each_path_is_the_trees_shallowest_into_its_goal(reacher_runs):
    c, trees = reacher_runs
    task = c.task
    by_run = {}
    for demo in c.hindsight_demonstrations:
        by_run.setdefault(int(demo["collector", "traj_ids"][0]), []).append(demo)
    assert set(by_run) <= set(trees) and by_run
    for run, demos in by_run.items():
        tree = trees[run]
        assert [int(d[HINDSIGHT_KEY][0]) for d in demos] == list(range(1, len(demos) + 1))
        assert len(demos) <= 8
        states = tree.observation[: len(tree)].astype(np.float64)
        for demo in demos:
            relabelled = states.copy()
            relabelled[:, 2:4] = demo["observation"][0, 2:4].numpy()
            reached = np.flatnonzero(task.is_goal(relabelled))
            assert tree.depth[reached].min() == len(demo)
            leaf = int(demo["tree", "node"][-1])
            assert leaf in reached


def test_the_planners_own_demonstrations_are_marked_and_unchanged(reacher_runs):
    c, _ = reacher_runs
    plain = R3LCollector(REACHER, frames_per_batch=2000, n_demos=2, budget=20_000, seed=0)
    plain.collect()
    assert len(plain.demonstrations) == len(c.demonstrations) == 2
    for a, b in zip(plain.demonstrations, c.demonstrations):
        assert (b[HINDSIGHT_KEY] == 0).all()
        assert (a == b.exclude(HINDSIGHT_KEY)).all()  # relabelling draws from its own stream


def test_relabelled_demonstrations_go_into_the_replay_buffer_and_survive_a_resume():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(20_000), batch_size=64)
    kw = dict(frames_per_batch=500, n_demos=2, budget=20_000, seed=1, hindsight=4)
    a = R3LCollector(REACHER, replay_buffer=rb, **kw)
    list(a)
    own, relabelled = a.demonstrations, a.hindsight_demonstrations
    assert len(rb) == sum(len(d) for d in own + relabelled)
    assert set(rb[:][HINDSIGHT_KEY].unique().tolist()) == {0} | {int(d[HINDSIGHT_KEY][0]) for d in relabelled}
    b = R3LCollector(REACHER, **kw)
    b.load_state_dict(a.state_dict())
    assert len(b.hindsight_demonstrations) == len(relabelled)
    for x, y in zip(relabelled, b.hindsight_demonstrations):
        assert (x == y).all()


def test_parallel_workers_return_the_same_relabelled_demonstrations_as_one():
    kw = dict(n_demos=2, max_runs=2, seed=3, budget=20_000, hindsight=3)
    one = collect_demonstrations(REACHER, **kw)
    two = collect_demonstrations(REACHER, num_workers=2, **kw)
    assert [r.run for r in one.runs] == [r.run for r in two.runs]
    assert len(one.hindsight) == len(two.hindsight) > 0
    for x, y in zip(one.hindsight, two.hindsight):
        assert (x == y).all()


def test_relabel_snapshot_moves_only_the_target():
    env = gym.make(REACHER).unwrapped
    obs, _ = env.reset(seed=0)
    for a in np.random.default_rng(0).uniform(-1, 1, size=(5, 2)):
        obs, *_ = env.step(a.astype(np.float32))
    snap = env.save_snapshot()
    moved = env.relabel_snapshot(snap, np.array([0.05, -0.1]))
    np.testing.assert_array_equal(env.save_snapshot(), snap)  # the simulator is where it was
    new_obs = env.restore_snapshot(moved)
    np.testing.assert_array_equal(new_obs[[0, 1, 4, 5]], obs[[0, 1, 4, 5]])
    np.testing.assert_array_equal(new_obs[2:4], np.float32([0.05, -0.1]))
    with pytest.raises(ValueError, match="within 0.2 of the origin"):
        env.relabel_snapshot(snap, np.array([0.3, 0.0]))


def test_tasks_without_a_goal_in_the_state_are_refused():
    with pytest.raises(ValueError, match="keeps no goal in its state"):
        hindsight_paths(None, get_task("r3l/PendulumSparse-v0"), 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="--hindsight: r3l/MountainCarSparse-v0 keeps no goal"):
        TrainConfig(hindsight=5)
    with pytest.raises(ValueError, match="--hindsight must be >= 0"):
        TrainConfig(task=REACHER, hindsight=-1)
    assert TrainConfig(hindsight=5, explore=False).hindsight == 5  # no exploration: nothing to relabel
