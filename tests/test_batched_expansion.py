"""Batched tree expansion: B nodes per iteration through a vectorised simulator."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import CLASSIC_TASKS, random_actions, replay_demo

from r3l_torchrl.collectors import R3LCollector
from r3l_torchrl.envs import get_task
from r3l_torchrl.modules import BLRLocalPolicy, blr_posterior
from r3l_torchrl.planning import (
    BatchedR3LPlanner,
    BruteForceIndex,
    ClassicBatchPropagator,
    EnvPropagator,
    GoalBiasedSampler,
    KDForestIndex,
    KDTreeIndex,
    make_planner,
)

MC = "r3l/MountainCarSparse-v0"


def _snapshots_along_random_walks(task_id, n, seed):
    """Snapshots of states reached by random actions (some near the horizon)."""
    env = gym.make(task_id).unwrapped
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        env.reset(seed=seed + k)
        for a in random_actions(env.action_space, int(rng.integers(0, env.task.horizon)), seed + k):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                break
        out.append(env.save_snapshot())
    return env, np.stack(out)


def _row_by_row(env, snapshots, actions):
    rows = []
    for snap, a in zip(snapshots, actions, strict=True):
        env.restore_snapshot(snap)
        obs, r, term, trunc, info = env.step(a)
        rows.append((obs, r, term, trunc, info["is_goal"], env.save_snapshot()))
    return rows


@pytest.mark.parametrize("task_id", CLASSIC_TASKS)
@pytest.mark.parametrize("device", [None, "cpu"])  # NumPy, and PyTorch tensors
def test_classic_batch_propagator_equals_the_single_env_row_by_row(task_id, device):
    env, snaps = _snapshots_along_random_walks(task_id, 48, seed=3)
    snaps[0, 1] = env.task.horizon - 1  # the next step reaches the horizon
    actions = random_actions(env.action_space, len(snaps), seed=4) * 1.5  # some out of bounds
    step = ClassicBatchPropagator(task_id, device=device).propagate(snaps, actions)
    for i, (obs, r, term, trunc, goal, snap) in enumerate(_row_by_row(env, snaps, actions)):
        np.testing.assert_allclose(step.observation[i], obs, rtol=0, atol=1e-6)
        np.testing.assert_allclose(step.snapshot[i], snap, rtol=0, atol=1e-9)
        assert (step.reward[i], step.terminated[i], step.truncated[i], step.is_goal[i]) == (
            pytest.approx(r),
            term,
            trunc,
            goal,
        )
    assert step.truncated[0] or step.terminated[0]


def test_propagators_refuse_foreign_snapshots():
    prop = ClassicBatchPropagator(MC)
    other = gym.make("r3l/PendulumSparse-v0").unwrapped
    other.reset(seed=0)
    with pytest.raises(ValueError, match="snapshots"):
        prop.propagate(other.save_snapshot()[None], np.zeros((1, 1)))
    with pytest.raises(ValueError, match="no batched dynamics"):
        ClassicBatchPropagator("r3l/ReacherSparse-v0")


def test_env_propagator_equals_the_env_on_mujoco():
    env, snaps = _snapshots_along_random_walks("r3l/ReacherSparse-v0", 6, seed=0)
    actions = random_actions(env.action_space, len(snaps), seed=1)
    step = EnvPropagator(gym.make("r3l/ReacherSparse-v0").unwrapped).propagate(snaps, actions)
    for i, (obs, r, term, trunc, goal, snap) in enumerate(_row_by_row(env, snaps, actions)):
        np.testing.assert_array_equal(step.observation[i], obs)
        np.testing.assert_array_equal(step.snapshot[i], snap)
        assert (step.reward[i], step.terminated[i], step.truncated[i], step.is_goal[i]) == (r, term, trunc, goal)


def test_rank_b_update_equals_rank_one_updates_and_the_closed_form():
    rng = np.random.default_rng(0)
    low, high = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    seq = BLRLocalPolicy(3, low, high, seed=0, refresh_every=0)
    bat = BLRLocalPolicy(3, low, high, seed=0, refresh_every=0)
    s, d, a = rng.uniform(-1, 1, (1300, 3)), rng.uniform(-0.1, 0.1, (1300, 3)), rng.uniform(-1, 1, (1300, 2))
    for x in zip(s, d, a, strict=True):
        seq.update(*x)
    i = 0
    for n in (1, 7, 64, 600, 628):  # crossing the 512-row blocks of exact statistics
        bat.update_batch(s[i : i + n], d[i : i + n], a[i : i + n])
        i += n
    np.testing.assert_allclose(bat.mu, seq.mu, atol=1e-10)
    np.testing.assert_allclose(bat.covariance(), seq.covariance(), atol=1e-10)
    mu, cov = blr_posterior(bat.features(np.concatenate([s, d], 1)), a, 0.1, 1.0)
    np.testing.assert_allclose(bat.mu, mu, atol=1e-9)
    bat.refresh()  # the exact statistics were folded in too
    np.testing.assert_allclose(bat.mu, mu, atol=1e-9)
    assert bat.n_updates == 1300


def test_act_batch_is_the_posterior_mean_with_random_rows_mixed_in():
    rng = np.random.default_rng(1)
    pi = BLRLocalPolicy(2, np.array([-1.0]), np.array([1.0]), seed=0, action_mode="mean")
    pi.update_batch(rng.uniform(-1, 1, (50, 2)), rng.uniform(-0.1, 0.1, (50, 2)), rng.uniform(-1, 1, (50, 1)))
    s, d = rng.uniform(-1, 1, (20, 2)), rng.uniform(-0.1, 0.1, (20, 2))
    expect = np.stack([pi.act(x, y, rng) for x, y in zip(s, d, strict=True)])
    np.testing.assert_allclose(pi.act_batch(s, d, rng), expect, atol=1e-12)
    pi.action_mode = "mixed"
    a = pi.act_batch(np.zeros((4000, 2)), np.zeros((4000, 2)), rng)
    mean = pi.mean(np.zeros(2), np.zeros(2))
    share_random = np.mean(~np.isclose(a[:, 0], np.clip(mean[0], -1, 1)))
    assert 0.17 < share_random < 0.23  # random_prob 0.2


def test_kd_forest_agrees_with_brute_force_across_merges_and_resume():
    rng = np.random.default_rng(1)
    forest, bf = KDForestIndex(4, leaf_size=8), BruteForceIndex(4)
    sizes = []
    for _step in range(120):  # batches of 1..40 points: leaves fill, trees merge in cascades
        n = int(rng.integers(1, 41))
        pts = rng.uniform(-1, 1, (n, 4))
        items = np.arange(len(bf), len(bf) + n) * 7
        forest.add_batch(pts, items)
        bf.add_batch(pts, items)
        q = rng.uniform(-1.2, 1.2, (16, 4))
        np.testing.assert_array_equal(forest.nearest_batch(q), bf.nearest_batch(q))
        assert forest.nearest(q[0]) == bf.nearest(q[0])
        sizes.append([hi - lo for lo, hi in forest._blocks])
    # A binary counter: block sizes are leaf_size * distinct powers of two, decreasing.
    last = sizes[-1]
    assert last == sorted(last, reverse=True) and len(set(last)) == len(last)
    assert all(s % 8 == 0 and ((s // 8) & (s // 8 - 1)) == 0 for s in last)
    assert sum(last) + 8 > len(bf) >= sum(last)
    again = KDForestIndex(4, leaf_size=8)
    again.load_state_dict(forest.state_dict())
    assert again._blocks == forest._blocks
    q = rng.uniform(-1, 1, (200, 4))
    np.testing.assert_array_equal(again.nearest_batch(q), forest.nearest_batch(q))
    with pytest.raises(LookupError):
        KDForestIndex(2).nearest_batch(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="leaf_size"):
        KDForestIndex(2, leaf_size=0)
    wide = KDForestIndex(40, leaf_size=8)  # above max_kd_dim: a scan, same answers
    pts = rng.uniform(-1, 1, (300, 40))
    wide.add_batch(pts, np.arange(300))
    assert not wide.use_kd and not wide._blocks
    q = rng.uniform(-1, 1, (20, 40))
    np.testing.assert_array_equal(wide.nearest_batch(q), np.linalg.norm(pts[None] - q[:, None], axis=-1).argmin(axis=1))


def test_batched_planner_indexes_with_a_kd_forest():
    planner = make_planner(gym.make(MC).unwrapped, get_task(MC), seed=0, expand_batch=16)
    planner.start(seed=0)
    assert isinstance(planner.index, KDForestIndex)
    assert planner.solve(5000).solved  # through the forest's merges (leaf 256)
    serial = make_planner(gym.make(MC).unwrapped, get_task(MC), seed=0, compiled=False)
    serial.start(seed=0)
    assert type(serial.index) is KDTreeIndex  # (the compiled planner's: IncrementalKDIndex)


def test_batched_nearest_and_sampling_agree_with_one_at_a_time():
    rng = np.random.default_rng(0)
    kd, bf = KDTreeIndex(3, min_buffer=16, buffer_factor=1.0), BruteForceIndex(3)
    pts = rng.uniform(-1, 1, (700, 3))
    kd.add_batch(pts[:400], np.arange(400) * 3)
    for i, p in enumerate(pts[400:], start=400):
        kd.add(p, 3 * i)
    bf.add_batch(pts, np.arange(700) * 3)
    q = rng.uniform(-1.2, 1.2, (64, 3))
    np.testing.assert_array_equal(kd.nearest_batch(q), [bf.nearest(x) for x in q])
    np.testing.assert_array_equal(bf.nearest_batch(q), [bf.nearest(x) for x in q])
    task = get_task("r3l/ReacherSparse-v0")
    sampler = GoalBiasedSampler(task, p_g=0.25)
    env = gym.make(task.id).unwrapped
    root, _ = env.reset(seed=0)
    sampler.set_root(root.astype(np.float64))
    s = sampler.sample_batch(rng, 4000)
    assert s.shape == (4000, task.state_dim) and np.all(np.abs(s) <= 1)
    static = list(task.static_dims)
    np.testing.assert_allclose(
        s[:, static], np.broadcast_to(task.normalize(root.astype(np.float64))[static], (4000, len(static)))
    )


def _batched(task_id, seed, batch):
    return make_planner(gym.make(task_id).unwrapped, get_task(task_id), seed=seed, expand_batch=batch)


def test_batched_planner_solves_mountain_car_in_18_of_20_runs_and_respects_the_budget():
    solved = 0
    for seed in range(20):
        p = _batched(MC, seed, 16)
        assert isinstance(p, BatchedR3LPlanner)
        p.start(seed=seed)
        res = p.solve(10_000)
        solved += res.solved
        assert res.timesteps <= 10_000
        tree = res.tree
        n = len(tree)
        assert np.all(tree.parent[1:n] < np.arange(1, n))  # parents come first
        np.testing.assert_allclose(tree.ret[1:n], tree.ret[tree.parent[1:n]] + tree.reward[1:n])
    assert solved >= 18
    p = _batched(MC, 0, 64)
    p.start(seed=0)
    assert p.solve(100).timesteps == 100  # the last iteration takes fewer than B


@pytest.mark.parametrize("task_id", [MC, "r3l/ReacherSparse-v0"])
def test_batched_collector_demonstrations_replay_through_make_env(task_id):
    c = R3LCollector(task_id, n_demos=2, budget=20_000, expand_batch=8, seed=0)
    demos = c.collect()
    assert len(demos) == 2
    for demo in demos:
        replay_demo(demo, task_id)
        assert bool(demo["next", "is_goal"][-1])


def test_bad_batch_settings():
    with pytest.raises(ValueError, match="expand_batch"):
        R3LCollector(MC, expand_batch=0)
    with pytest.raises(ValueError, match="no batched dynamics"):
        make_planner(
            gym.make("r3l/ReacherSparse-v0").unwrapped,
            get_task("r3l/ReacherSparse-v0"),
            expand_batch=4,
            expand_device="cpu",
        )


def test_batched_planner_resumes_exactly():
    whole = _batched(MC, 3, 16)
    whole.start(seed=3)
    whole.run(480)
    state = whole.state_dict()
    whole.run(800)
    again = _batched(MC, 3, 16)
    again.load_state_dict(state)
    again.run(800)
    n = len(whole.tree)
    assert len(again.tree) == n and again.timesteps == whole.timesteps
    np.testing.assert_array_equal(again.tree.snapshot[:n], whole.tree.snapshot[:n])
