"""The planner: nearest neighbours, statistical success, tree invariants, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from r3l_torchrl.envs import get_task
from r3l_torchrl.modules import RandomLocalPolicy
from r3l_torchrl.planning import (
    BruteForceIndex,
    GoalAtRest,
    GoalBiasedSampler,
    KDForestIndex,
    KDTreeIndex,
    MinReturn,
    PlannerStatus,
    R3LPlanner,
    make_planner,
    task_success,
)


def test_kdtree_index_agrees_with_brute_force_across_rebuilds():
    rng = np.random.default_rng(0)
    kd, bf = KDTreeIndex(4, min_buffer=16, buffer_factor=1.0), BruteForceIndex(4)
    for i in range(3000):
        p = rng.uniform(-1, 1, 4)
        kd.add(p, 10 * i)
        bf.add(p, 10 * i)
        if i % 7 == 0:
            q = rng.uniform(-1.2, 1.2, 4)
            assert kd.nearest(q) == bf.nearest(q)
    state = kd.state_dict()
    again = KDTreeIndex(4, min_buffer=16, buffer_factor=1.0)
    again.load_state_dict(state)
    for q in rng.uniform(-1, 1, (50, 4)):
        assert again.nearest(q) == kd.nearest(q)
    with pytest.raises(LookupError):
        KDTreeIndex(2).nearest(np.zeros(2))
    # High dimensions scan (a k-d tree there is slower than a scan), with the same answers.
    hi, hb = KDTreeIndex(40, min_buffer=16), BruteForceIndex(40)
    for i in range(500):
        p = rng.uniform(-1, 1, 40)
        hi.add(p, i)
        hb.add(p, i)
    assert not hi.use_kd
    for q in rng.uniform(-1, 1, (20, 40)):
        assert hi.nearest(q) == hb.nearest(q)


@pytest.mark.parametrize("dim", [3, 15, 40])  # k-d tree (15: Hand Reach's goal dims) and scan
def test_removed_points_are_never_found_again(dim):
    rng = np.random.default_rng(dim)
    kd = KDTreeIndex(dim, min_buffer=16, buffer_factor=1.0, max_removed=5)
    bf, live = BruteForceIndex(dim), []
    for i in range(2000):
        p = rng.normal(size=dim)
        kd.add(p, 3 * i)
        bf.add(p, 3 * i)
        live.append(3 * i)
        if i % 3 == 2:  # removals in the k-d tree and in the buffer, before and after rebuilds
            gone = live.pop(int(rng.integers(len(live))))
            kd.remove(gone)
            bf.remove(gone)
        q = rng.normal(size=dim)
        found = kd.nearest(q)
        assert found == bf.nearest(q) and found in live
        if i % 97 == 0:
            queries = rng.normal(size=(9, dim))
            np.testing.assert_array_equal(kd.nearest_batch(queries), bf.nearest_batch(queries))
            again = KDTreeIndex(dim, min_buffer=16, buffer_factor=1.0, max_removed=5)
            again.load_state_dict(kd.state_dict())
            assert len(again) == len(kd) == len(live) and again.nearest(q) == found
    with pytest.raises(KeyError, match="no point for item 1"):
        kd.remove(1)
    with pytest.raises(KeyError, match=f"no point for item {gone}"):
        kd.remove(gone)  # already removed
    one = KDTreeIndex(dim)
    one.add(np.zeros(dim), 7)
    one.remove(7)
    with pytest.raises(LookupError, match="empty index"):
        one.nearest(np.zeros(dim))
    with pytest.raises(NotImplementedError, match="KDForestIndex does not remove"):
        KDForestIndex(dim).remove(0)


def _planner(task_id, policy="blr", seed=0, p_g=0.05, **kw):
    return make_planner(gym.make(task_id).unwrapped, get_task(task_id), p_g=p_g, local_policy=policy, seed=seed, **kw)


@pytest.mark.parametrize("task_id", ["r3l/MountainCarSparse-v0", "r3l/PendulumSparse-v0"])
def test_goal_found_in_19_of_20_seeded_runs_within_5k_timesteps(task_id):
    solved = 0
    for seed in range(20):
        p = _planner(task_id, seed=seed)
        p.start(seed=seed)
        solved += p.solve(5000).solved
    assert solved >= 19


def test_tree_invariants_and_solution_path():
    p = _planner("r3l/MountainCarSparse-v0", seed=3)
    p.start(seed=3)
    res = p.solve(5000)
    assert res.solved and res.status is PlannerStatus.EXACT_SOLUTION
    tree, n = res.tree, len(res.tree)
    assert n <= res.timesteps + 1  # one node per kept timestep, plus the root
    par = tree.parent[1:n]
    assert np.all(par < np.arange(1, n))
    np.testing.assert_array_equal(tree.depth[1:n], tree.depth[par] + 1)
    np.testing.assert_allclose(tree.ret[1:n], tree.ret[par] + tree.reward[1:n])
    # No node was expanded from an episode end (terminated or at the horizon).
    ended = tree.terminated[:n] | tree.truncated[:n]
    assert not ended[par].any()
    assert tree.depth[:n].max() <= get_task("r3l/MountainCarSparse-v0").horizon
    path = res.path
    assert path[0] == 0 and path[-1] == res.leaf and tree.is_goal[res.leaf]
    assert res.trajectory_length == tree.depth[res.leaf]
    assert not tree.is_goal[path[:-1]].any()


def test_horizon_nodes_are_not_expanded():
    # Unbiased random search on Pendulum reaches the 100-step horizon on many branches.
    p = _planner("r3l/PendulumSparse-v0", policy="random", p_g=0.0, seed=1)
    p.start(seed=1)
    p.run(3000, budget=3000)
    tree, n = p.tree, len(p.tree)
    assert tree.truncated[:n].any()
    assert not tree.truncated[tree.parent[1:n]].any()
    assert tree.depth[:n].max() <= 100


def test_budget_is_respected_and_reported():
    p = _planner("r3l/AcrobotSparse-v0", seed=0)
    p.start(seed=0)
    res = p.solve(300)
    assert not res.solved and res.status is PlannerStatus.TIMEOUT and res.timesteps == 300
    assert res.leaf == -1 and len(res.path) == 0


def test_min_return_criterion_without_a_goal_set():
    # Theorem 2: success is a whole episode with return >= R_hat; MountainCar episodes
    # end at the goal, so a return of at least -150 means reaching it within 150 steps.
    p = _planner("r3l/MountainCarSparse-v0", seed=0, p_g=0.0, success=MinReturn(-150.0))
    p.start(seed=0)
    res = p.solve(10_000)
    assert res.solved
    leaf = res.leaf
    assert res.tree.ret[leaf] >= -150 and (res.tree.terminated[leaf] or res.tree.truncated[leaf])


@pytest.mark.parametrize("expand_batch", [1, 8])
def test_goal_at_rest_paths_end_in_the_goal_set_at_rest(expand_batch):
    # The paper's planner reaches Pendulum's goal set swinging through it; at rest is a
    # stricter goal, found in 9 of 10 seeded runs within 20k timesteps (measured: 10 of
    # 10, 0.6k-5.5k serially), each path's last state in the goal set with |theta_dot| <= 0.5.
    task = get_task("r3l/PendulumSparse-v0")
    success = task_success(task, 0.5)
    assert success == GoalAtRest((1,), 0.5)
    solved, speeds = 0, []
    for seed in range(10):
        p = _planner("r3l/PendulumSparse-v0", seed=seed, success=success, expand_batch=expand_batch)
        p.start(seed=seed)
        res = p.solve(20_000)
        if res.solved:
            solved += 1
            last = res.tree.observation[res.leaf].astype(np.float64)
            assert task.is_goal(last) and abs(last[1]) <= 0.5
            # every goal state on the way that was not at rest did not end the search
            speeds += [abs(res.tree.observation[n][1]) for n in res.path[:-1] if res.tree.is_goal[n]]
    assert solved >= 9
    assert speeds and all(v > 0.5 for v in speeds)


def test_goal_at_rest_criterion_and_bad_input():
    import dataclasses

    rest = GoalAtRest((2, 3), 0.5)
    fast = np.array([0.0, 0.1, 0.2, -0.7])
    assert rest(is_goal=True, ret=0.0, episode_end=False, state=fast * [1, 1, 1, 0.5])
    assert not rest(is_goal=True, ret=0.0, episode_end=False, state=fast)
    assert not rest(is_goal=False, ret=0.0, episode_end=False, state=np.zeros(4))
    pendulum = get_task("r3l/PendulumSparse-v0")
    assert task_success(pendulum, 0.0) == task_success(pendulum)  # GoalReached, the paper's
    with pytest.raises(ValueError, match="goal_at_rest must be >= 0, got -1"):
        task_success(pendulum, -1)
    with pytest.raises(ValueError, match="names no velocity dimensions"):
        task_success(dataclasses.replace(pendulum, velocity_dims=()), 0.5)
    with pytest.raises(ValueError, match="max_speed must be > 0"):
        GoalAtRest((1,), 0.0)
    with pytest.raises(ValueError, match=r"velocity_dims \(2,\) outside 0..1"):
        dataclasses.replace(pendulum, velocity_dims=(2,))


@pytest.mark.parametrize(
    "task_id, options",
    [
        ("r3l/PendulumSparse-v0", {}),
        # load_state_dict rebuilds the goal index from the tree: the same keys as grown
        (
            "r3l/ReacherSparse-v0",
            {"p_g": 0.3, "goal_subspace": True, "goal_lookahead": 1.0, "success": MinReturn(float("inf"))},
        ),
        # ... without the nodes goal_tries retired; the residual policy's posterior
        (
            "r3l/ReacherSparse-v0",
            {
                "p_g": 0.5,
                "goal_subspace": True,
                "goal_tries": 2,
                "policy": "residual",
                "success": MinReturn(float("inf")),
            },
        ),
    ],
)
def test_state_dict_resume_continues_exactly(task_id, options):
    a = _planner(task_id, seed=5, **options)
    a.start(seed=5)
    a.run(400)
    state = a.state_dict()
    b = _planner(task_id, seed=5, **options)
    b.load_state_dict(state)
    a.run(300)
    b.run(300)
    n = len(a.tree)
    assert len(b.tree) == n
    np.testing.assert_array_equal(a.tree.observation[:n], b.tree.observation[:n])
    np.testing.assert_array_equal(a.tree.parent[:n], b.tree.parent[:n])


class _BareProtocol:
    """An env seen through the snapshot protocol alone (no ``step_from``, no
    ``step_from_batch``)."""

    def __init__(self, env):
        self._env = env

    @property
    def unwrapped(self):
        return self

    def __getattr__(self, name):
        if name in ("step_from", "step_from_batch"):
            raise AttributeError(name)
        return getattr(self._env, name)


@pytest.mark.parametrize("task_id", ["r3l/PendulumSparse-v0", "r3l/ReacherSparse-v0"])
def test_planner_grows_the_same_tree_without_step_from(task_id):
    # step_from is an optional shortcut: restore_snapshot + step must give the same tree.
    trees = []
    for env in (gym.make(task_id).unwrapped, _BareProtocol(gym.make(task_id).unwrapped)):
        p = make_planner(env, get_task(task_id), seed=2, success=MinReturn(float("inf")))
        assert (p._step_from.__name__ == "step_from") != isinstance(env, _BareProtocol)
        p.start(seed=2)
        p.run(600)
        trees.append(p.tree)
    n = len(trees[0])
    assert len(trees[1]) == n > 300
    for name in ("observation", "snapshot", "action", "parent"):
        np.testing.assert_array_equal(getattr(trees[0], name)[:n], getattr(trees[1], name)[:n])


def test_batched_planner_grows_the_same_tree_without_step_from_batch():
    # step_from_batch is an optional shortcut of EnvPropagator: row by row, same tree.
    task_id = "r3l/ReacherSparse-v0"
    trees = []
    for env in (gym.make(task_id).unwrapped, _BareProtocol(gym.make(task_id).unwrapped)):
        p = make_planner(env, get_task(task_id), seed=2, success=MinReturn(float("inf")), expand_batch=8)
        assert (p.propagator._step_from_batch is None) == isinstance(env, _BareProtocol)
        p.start(seed=2)
        p.run(800)
        trees.append(p.tree)
    n = len(trees[0])
    assert len(trees[1]) == n > 400
    for name in ("observation", "snapshot", "action", "parent", "reward"):
        np.testing.assert_array_equal(getattr(trees[0], name)[:n], getattr(trees[1], name)[:n])


def test_goal_connect_extends_the_newest_node_while_it_gets_closer():
    k = 3
    p = _planner("r3l/PendulumSparse-v0", seed=1, p_g=0.5, goal_connect=k)
    p.start(seed=1)
    calls, step = [], p._connect_step  # calls hold each connect, so their ids stay unique

    def spy():
        c, node = p._connect, p._env_at
        gap = float(np.linalg.norm((p._norm[node] - c.s_rand)[p._goal_dims])) if node >= 0 else None
        best, left = c.best, c.left
        out = step()
        calls.append((c, node, gap, best, left, out))
        return out

    p._connect_step = spy
    p.run(600)
    per_connect: dict[int, int] = {}
    for c, node, gap, best, left, out in calls:
        if out is None:  # stopped: out of steps, no node to extend, or no closer
            assert left == 0 or node < 0 or gap >= best or p.tree.terminated[node] or p.tree.truncated[node]
        else:  # continued: from the newest node, which is closer than the one before
            assert out[0] == node and gap < best and left >= 1
            per_connect[id(c)] = per_connect.get(id(c), 0) + 1
    assert max(per_connect.values()) <= k
    assert sum(n >= 2 for n in per_connect.values()) >= 5  # chains do form


def test_goal_connect_is_unaffected_by_how_run_is_split_and_resumes_exactly():
    def planner():
        p = _planner("r3l/PendulumSparse-v0", seed=2, p_g=0.3, goal_connect=5)
        p.start(seed=2)
        return p

    whole, pieces = planner(), planner()
    whole.run(500)
    state, at = None, 0
    for _ in range(500):
        pieces.run(1)
        if state is None and pieces._connect is not None and len(pieces.tree) > 250:
            state, at = pieces.state_dict(), pieces.timesteps  # mid-connect
    assert state is not None
    n = len(whole.tree)
    assert len(pieces.tree) == n
    np.testing.assert_array_equal(whole.tree.parent[:n], pieces.tree.parent[:n])
    np.testing.assert_array_equal(whole.tree.observation[:n], pieces.tree.observation[:n])
    resumed = _planner("r3l/PendulumSparse-v0", seed=2, p_g=0.3, goal_connect=5)
    resumed.load_state_dict(state)
    resumed.run(500 - at)
    assert len(resumed.tree) == n
    np.testing.assert_array_equal(whole.tree.parent[:n], resumed.tree.parent[:n])
    np.testing.assert_array_equal(whole.tree.observation[:n], resumed.tree.observation[:n])


def _goal_keys(p, lookahead):
    """Where each expandable node should sit in the goal index: s + L (s - s_parent)."""
    n, tree, g = len(p.tree), p.tree, p.goal_index.dims
    parent = np.where(tree.parent[:n] < 0, np.arange(n), tree.parent[:n])
    s = p._norm[:n]
    keys = s[:, g] + lookahead * (s[:, g] - s[parent][:, g])
    expandable = ~(tree.terminated[:n] | tree.truncated[:n])
    return keys, np.flatnonzero(expandable)


@pytest.mark.parametrize("expand_batch", [1, 8])
@pytest.mark.parametrize("lookahead", [0.0, 1.0])
def test_goal_subspace_index_holds_each_node_at_its_lookahead(lookahead, expand_batch):
    # Goal-biased samples are matched against the nodes' goal coordinates, moved on by
    # `lookahead` times their last step (0: where they stand); a brute-force scan of
    # those keys must find the index's node nearest (ties: equal children of one node),
    # whichever way the tree was grown.
    p = _planner(
        "r3l/ReacherSparse-v0",
        seed=3,
        p_g=0.3,
        goal_subspace=True,
        goal_lookahead=lookahead,
        expand_batch=expand_batch,
        success=MinReturn(float("inf")),
    )
    p.start(seed=3)
    p.run(600)
    keys, nodes = _goal_keys(p, lookahead)
    assert len(nodes) > 300
    if lookahead:
        assert np.abs(keys[nodes] - p._norm[nodes][:, p.goal_index.dims]).max() > 0.05
    rng = np.random.default_rng(0)
    for q in rng.uniform(-1, 1, (200, len(p.goal_index.dims))):
        d = np.einsum("ij,ij->i", keys - q, keys - q)
        found = p.goal_index.index.nearest(q)
        assert found in nodes and d[found] == d[nodes].min()


def test_goal_lookahead_finds_reacher_goals_sooner():
    # Reacher's fingertip moves ~0.06 a step near the target, six times the goal's
    # radius, so the node nearest a goal sample is often one about to overshoot it; the
    # node whose next position is nearest is a better start. Measured over seeds 0-99
    # within 1000 timesteps: 63 solved by the plain planner, 65 with goal_subspace
    # alone, 81 with goal_lookahead 1 (benchmarks/goal_lookahead.py: the full budget).
    solved = 0
    for seed in range(100):
        p = _planner("r3l/ReacherSparse-v0", seed=seed, goal_subspace=True, goal_lookahead=1.0)
        p.start(seed=seed)
        solved += p.solve(1000).solved
    assert solved >= 72


def test_goal_tries_retires_a_node_after_k_goal_samples():
    # With every sample a goal sample the same node would answer them all (the trap
    # goal_tries exists for); with goal_tries=K no node answers more than K, a node that
    # answered K is out of the goal index, and the uniform-sample index keeps it.
    trapped = _planner("r3l/ReacherSparse-v0", seed=1, p_g=1.0, goal_subspace=True, success=MinReturn(float("inf")))
    trapped.start(seed=1)
    picks = {}
    target = trapped._target

    def counting(rng):
        out = target(rng)
        picks[out[0]] = picks.get(out[0], 0) + 1
        return out

    trapped._target = counting
    trapped.run(300)
    assert max(picks.values()) > 50
    p = _planner(
        "r3l/ReacherSparse-v0", seed=1, p_g=1.0, goal_subspace=True, goal_tries=3, success=MinReturn(float("inf"))
    )
    p.start(seed=1)
    p.run(300)
    n = len(p.tree)
    picked = p.goal_index.picks[:n]
    assert picked.max() == 3 and picked.sum() == 300
    retired = np.flatnonzero(picked == 3)
    assert len(retired) >= 50
    keys, nodes = _goal_keys(p, 0.0)
    live = np.setdiff1d(nodes, retired)
    for q in np.random.default_rng(0).uniform(-1, 1, (100, len(p.goal_index.dims))):
        found = p.goal_index.index.nearest(q)
        d = np.einsum("ij,ij->i", keys - q, keys - q)
        assert found in live and d[found] == d[live].min()
    assert len(p.index) == len(nodes)  # every expandable node, retired ones included


class _SpyResidual(RandomLocalPolicy):
    """Random actions, recording the node actions the planner passes."""

    uses_node_action = True

    def __init__(self, low, high):
        super().__init__(low, high)
        self.acts, self.updates = [], []

    def act(self, state, delta, rng, node_action=None):
        self.acts.append((state.copy(), node_action.copy()))
        return super().act(state, delta, rng)

    def update(self, state, delta, action, node_action=None):
        self.updates.append(node_action.copy())

    def act_batch(self, states, deltas, rng, node_actions=None):
        self.acts.extend(zip(states.copy(), node_actions.copy(), strict=True))
        return super().act_batch(states, deltas, rng)

    def update_batch(self, states, deltas, actions, node_actions=None):
        self.updates.extend(node_actions.copy())


@pytest.mark.parametrize("expand_batch", [1, 8])
def test_planner_passes_the_node_action_to_policies_that_use_it(expand_batch):
    # The action that led to the node extended; at the root, the env's rest_action()
    # (Hand Reach: the actuators' current positions, not the zeros of the middle).
    task_id = "r3l/HandReachSparse-v0"
    env = gym.make(task_id).unwrapped
    spy = _SpyResidual(env.action_space.low, env.action_space.high)
    p = make_planner(env, get_task(task_id), local_policy=spy, seed=0, expand_batch=expand_batch)
    p.start(seed=0)
    rest = env.rest_action()
    p.run(200)
    tree = p.tree
    n = len(tree)
    norm = p._norm[:n]
    assert len(spy.acts) == 200 and len(spy.updates) == n - 1
    for state, node_action in spy.acts:
        node = int(np.flatnonzero((norm == state).all(axis=1))[0])
        want = rest if node == 0 else tree.action[node]
        np.testing.assert_array_equal(node_action, want.astype(np.float64))
    assert sum(np.array_equal(a, rest.astype(np.float64)) for _, a in spy.acts) >= 1
    assert np.abs(rest).max() > 0.3


def test_hand_rest_action_holds_the_hand():
    env = gym.make("r3l/HandReachSparse-v0").unwrapped
    obs, _ = env.reset(seed=3)
    snap, rest = env.save_snapshot(), env.rest_action()
    for _ in range(5):
        env.step(env.action_space.sample())
    assert np.abs(env.rest_action() - rest).max() > 0.1  # it follows the hand
    env.restore_snapshot(snap)
    np.testing.assert_array_equal(env.rest_action(), rest)  # ... also to a restored state
    for _ in range(3):
        held, *_ = env.step(rest)
    moved = np.linalg.norm((held[48:63] - obs[48:63]).reshape(5, 3), axis=1)
    assert moved.max() < 0.015  # the goal's tolerance is 0.02 per fingertip
    for _ in range(3):
        middle, *_ = env.step(np.zeros(20, dtype=np.float32))
    assert np.linalg.norm((middle[48:63] - obs[48:63]).reshape(5, 3), axis=1).max() > 0.03


def test_residual_policy_with_goal_tries_solves_hand_reach():
    # Hand Reach's actions are joint targets: the residual policy corrects the node's own
    # action, and goal_tries keeps one node from answering every goal sample. Measured
    # (benchmarks/hand_reach.py, table1.py): 20 of 20 seeds within 5.3k timesteps, seeds
    # 0-3 here in 3856, 4199, 5267, 1947. Without the state in its features
    # (condition_on_state=False) seed 2 is not solved within 50k; the paper's pi_l or
    # random actions with the same options, or the paper's planner, solve none of 0-9.
    for seed in range(4):
        p = _planner("r3l/HandReachSparse-v0", policy="residual", seed=seed, goal_subspace=True, goal_tries=10)
        p.start(seed=seed)
        assert p.solve(8_000).solved, f"seed {seed}"


# ----------------------------------------------------------- bad input, before any step
class _CountingEnv(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.steps = 0

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def test_p_g_outside_unit_interval():
    with pytest.raises(ValueError, match=r"p_g .* \[0, 1\], got 1.5"):
        GoalBiasedSampler(get_task("r3l/PendulumSparse-v0"), 1.5)


def test_non_positive_budget():
    p = _planner("r3l/PendulumSparse-v0")
    p.start(seed=0)
    with pytest.raises(ValueError, match="budget must be a positive"):
        p.solve(0)


def test_env_without_snapshots():
    task = get_task("r3l/PendulumSparse-v0")
    with pytest.raises(TypeError, match="missing snapshot_size, save_snapshot, restore_snapshot"):
        R3LPlanner(gym.make("Pendulum-v1"), task, RandomLocalPolicy([-2.0], [2.0]), GoalBiasedSampler(task))


def test_goal_sampler_that_does_not_match_the_state():
    import dataclasses

    task = get_task("r3l/PendulumSparse-v0")
    bad = dataclasses.replace(task, goal_values=lambda state, rng: np.array([0.0, 1.0]))
    env = gym.make("r3l/PendulumSparse-v0").unwrapped
    sampler = GoalBiasedSampler(bad)
    with pytest.raises(ValueError, match=r"goal sampler returned values of shape \(2,\) for 1 goal"):
        sampler.set_root(np.zeros(2))
    p = R3LPlanner(env, bad, RandomLocalPolicy([-2.0], [2.0]), sampler)
    steps_before = env.elapsed_steps
    with pytest.raises(ValueError, match="goal sampler"):
        p.start(seed=0)
    assert env.elapsed_steps == steps_before == 0


def test_task_that_does_not_match_the_env():
    with pytest.raises(ValueError, match="task's state has 2 dimensions"):
        R3LPlanner(
            gym.make("r3l/AcrobotSparse-v0").unwrapped,
            get_task("r3l/PendulumSparse-v0"),
            RandomLocalPolicy([-1.0], [1.0]),
            GoalBiasedSampler(get_task("r3l/PendulumSparse-v0")),
        )


def test_bad_goal_connect():
    with pytest.raises(ValueError, match="goal_connect must be an integer >= 0, got -1"):
        _planner("r3l/PendulumSparse-v0", goal_connect=-1)
    with pytest.raises(ValueError, match="goal_connect needs expand_batch 1 .one extension at a time"):
        _planner("r3l/PendulumSparse-v0", goal_connect=2, expand_batch=4)


def test_bad_goal_lookahead():
    with pytest.raises(ValueError, match="goal_lookahead must be a finite number >= 0, got -1"):
        _planner("r3l/ReacherSparse-v0", goal_subspace=True, goal_lookahead=-1)
    with pytest.raises(ValueError, match="goal_lookahead must be a finite number >= 0, got inf"):
        _planner("r3l/ReacherSparse-v0", goal_subspace=True, goal_lookahead=float("inf"))
    with pytest.raises(ValueError, match="goal_lookahead needs goal_subspace=True"):
        _planner("r3l/ReacherSparse-v0", goal_lookahead=1.0)


def test_bad_goal_tries():
    with pytest.raises(ValueError, match="goal_tries must be an integer >= 0, got -1"):
        _planner("r3l/ReacherSparse-v0", goal_subspace=True, goal_tries=-1)
    with pytest.raises(ValueError, match="goal_tries must be an integer >= 0, got 2.5"):
        _planner("r3l/ReacherSparse-v0", goal_subspace=True, goal_tries=2.5)
    with pytest.raises(ValueError, match="goal_tries needs goal_subspace=True"):
        _planner("r3l/ReacherSparse-v0", goal_tries=3)
    with pytest.raises(ValueError, match="goal_tries needs expand_batch 1 .the serial planner"):
        _planner("r3l/ReacherSparse-v0", goal_subspace=True, goal_tries=3, expand_batch=4)
