"""The seven sparse tasks: registration, exact snapshots at both levels, task data."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from conftest import ALL_TASKS, CLASSIC_TASKS, random_actions
from torchrl.envs.utils import check_env_specs, step_mdp

import r3l_torchrl
from r3l_torchrl.envs import SnapshotGymWrapper, SnapshotTransform, get_task, make_env
from r3l_torchrl.envs.classic import (
    acrobot_step,
    cartpole_swingup_step,
    mountain_car_step,
    pendulum_step,
)
from r3l_torchrl.envs.mujoco_tasks import reacher_fingertip, reacher_inverse_kinematics


def test_seven_ids_construct_and_match_their_specs(task_id):
    env = gym.make(task_id)
    spec = get_task(task_id)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (spec.state_dim,) and obs.dtype == np.float32
    assert env.unwrapped.snapshot_size == env.unwrapped.save_snapshot().shape[0]
    expected_dims = {
        "r3l/MountainCarSparse-v0": 2,
        "r3l/PendulumSparse-v0": 2,
        "r3l/AcrobotSparse-v0": 4,
        "r3l/CartpoleSwingupSparse-v0": 4,
        "r3l/ReacherSparse-v0": 6,
        "r3l/FetchReachSparse-v0": 13,
        "r3l/HandReachSparse-v0": 78,
    }
    assert spec.state_dim == expected_dims[task_id]
    assert len(ALL_TASKS) == 7


def _gym_rollout(env, actions):
    return [env.step(a)[:4] for a in actions]


def test_gym_level_snapshot_round_trip_is_exact(task_id):
    env = gym.make(task_id).unwrapped
    env.reset(seed=3)
    for a in random_actions(env.action_space, 7, seed=1):
        env.step(a)
    snap = env.save_snapshot()
    actions = random_actions(env.action_space, 50, seed=2)
    first = _gym_rollout(env, actions)
    env.restore_snapshot(snap)
    again = _gym_rollout(env, actions)
    for (o1, r1, t1, tr1), (o2, r2, t2, tr2) in zip(first, again):
        np.testing.assert_array_equal(o1, o2)
        assert (r1, t1, tr1) == (r2, t2, tr2)


def test_snapshot_restores_into_a_fresh_instance(task_id):
    # Worker processes restore snapshots made elsewhere: a new env must continue alike.
    a_env = gym.make(task_id).unwrapped
    a_env.reset(seed=5)
    snap = a_env.save_snapshot()
    b_env = gym.make(task_id).unwrapped
    b_env.reset(seed=99)
    np.testing.assert_array_equal(b_env.restore_snapshot(snap), a_env.restore_snapshot(snap))
    actions = random_actions(a_env.action_space, 20, seed=0)
    for (o1, *rest1), (o2, *rest2) in zip(_gym_rollout(a_env, actions), _gym_rollout(b_env, actions)):
        np.testing.assert_array_equal(o1, o2)
        assert rest1 == rest2


def test_restore_returns_the_saved_observation(task_id):
    env = gym.make(task_id).unwrapped
    env.reset(seed=0)
    for a in random_actions(env.action_space, 3, seed=0):
        obs = env.step(a)[0]
    snap = env.save_snapshot()
    env.step(random_actions(env.action_space, 1, seed=9)[0])
    np.testing.assert_array_equal(env.restore_snapshot(snap), obs)


def _walk_snapshots(task_id, n=6):
    """An env, the snapshots along an ``n``-step random walk from a reset, ``n`` actions."""
    env = gym.make(task_id).unwrapped
    env.reset(seed=4)
    snaps = []
    for a in random_actions(env.action_space, n, seed=3):
        env.step(a)
        snaps.append(env.save_snapshot())
    return env, snaps, random_actions(env.action_space, n, seed=8)


def test_step_from_equals_restore_then_step(task_id):
    # The planner's one call per iteration skips what only the restored observation
    # needed; what it returns and the state it leaves must be the two calls'.
    env, snaps, actions = _walk_snapshots(task_id)
    for snap, a in zip(snaps[::-1], actions):  # each from a state the env is not in
        env.restore_snapshot(snap)
        o1, *rest1 = env.step(a)
        after1 = env.save_snapshot()
        env.step(a)  # move on, so the next call must restore
        o2, *rest2 = env.step_from(snap, a)
        np.testing.assert_array_equal(o1, o2)
        assert rest1 == rest2
        np.testing.assert_array_equal(env.save_snapshot(), after1)
    with pytest.raises(ValueError, match="another task|snapshot"):
        env.step_from(np.zeros(env.snapshot_size), actions[0])


def test_step_from_batch_equals_step_from_row_by_row(task_id):
    # The batched planner's one call per iteration: every row must be step_from's and
    # save_snapshot's, the bookkeeping done on the batch changing nothing.
    env, snaps, actions = _walk_snapshots(task_id)
    snaps, actions = np.array(snaps), np.array(actions)
    snaps[2, 1] = env.task.horizon - 1  # the step counter: this row reaches the horizon
    obs, reward, term, trunc, goal, out = env.step_from_batch(snaps, actions)
    np.testing.assert_array_equal(env.save_snapshot(), out[-1])
    assert trunc[2] or term[2]
    for i, (snap, a) in enumerate(zip(snaps, actions)):
        o, r, te, tr, info = env.step_from(snap, a)
        np.testing.assert_array_equal(obs[i], o)
        assert (reward[i], term[i], trunc[i], goal[i]) == (r, te, tr, info["is_goal"])
        np.testing.assert_array_equal(out[i], env.save_snapshot())
    before = env.save_snapshot()
    with pytest.raises(ValueError, match="expected snapshots"):
        env.step_from_batch(snaps[:, :-1], actions)
    with pytest.raises(ValueError, match="expected actions"):
        env.step_from_batch(snaps, actions[:-1])
    with pytest.raises(ValueError, match="float64"):
        env.step_from_batch(snaps.astype(np.float32), actions)
    foreign = snaps.copy()
    foreign[-1, 0] = 0.0  # the last row's task tag: refused before the first row steps
    with pytest.raises(ValueError, match="another task"):
        env.step_from_batch(foreign, actions)
    np.testing.assert_array_equal(env.save_snapshot(), before)  # refused before any step


def _torchrl_rollout(env, td, actions):
    out = []
    for a in actions:
        td = td.clone()
        td["action"] = torch.as_tensor(a)
        td = env.step(td)
        out.append(td["next"].exclude("snapshot").clone())
        td = step_mdp(td)
    return out


def test_torchrl_level_snapshot_round_trip_is_exact(task_id):
    env = make_env(task_id)
    env.set_seed(11)
    td = env.reset()
    for a in random_actions(env.base_env._env.action_space, 5, seed=4):
        td["action"] = torch.as_tensor(a)
        td = step_mdp(env.step(td))
    saved = td.select("snapshot").clone()
    actions = random_actions(env.base_env._env.action_space, 50, seed=5)
    first = _torchrl_rollout(env, td, actions)
    restored = env.reset(saved, set_state=True)
    torch.testing.assert_close(restored["observation"], td["observation"], rtol=0, atol=0)
    torch.testing.assert_close(restored["snapshot"], saved["snapshot"], rtol=0, atol=0)
    again = _torchrl_rollout(env, restored, actions)
    for x, y in zip(first, again):
        for key in ("observation", "reward", "done", "terminated", "truncated"):
            assert torch.equal(x[key], y[key]), key


def test_check_env_specs_passes(task_id):
    env = make_env(task_id)
    check_env_specs(env, seed=0)
    assert env.observation_spec["snapshot"].dtype == torch.float64
    assert "snapshot" in env.state_spec.keys()


def test_horizon_truncates_exactly(task_id):
    env = gym.make(task_id).unwrapped
    spec = get_task(task_id)
    env.reset(seed=0)
    snap = env.save_snapshot()
    snap[1] = spec.horizon - 2  # the step counter is part of the snapshot
    env.restore_snapshot(snap)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    _, _, term, trunc, _ = env.step(zero)
    assert not trunc or term
    _, _, term, trunc, _ = env.step(zero)
    assert trunc != term and env.elapsed_steps == spec.horizon


@pytest.mark.parametrize("task_id", CLASSIC_TASKS)
def test_classic_horizon_in_full(task_id):
    env = gym.make(task_id)
    env.reset(seed=0)
    zero = np.zeros(env.action_space.shape, dtype=np.float32)
    for t in range(1, get_task(task_id).horizon + 1):
        _, _, term, trunc, _ = env.step(zero)
        assert not term
        assert trunc == (t == get_task(task_id).horizon)


# ----------------------------------------------------------- goals and rewards on made-up states
def _set_classic(env, state, steps=0):
    snap = env.save_snapshot()
    snap[1] = steps
    snap[2:] = state
    return env.restore_snapshot(snap)


@pytest.mark.parametrize(
    "task_id, state, in_goal",
    [
        ("r3l/MountainCarSparse-v0", [0.45, 0.0], True),
        ("r3l/MountainCarSparse-v0", [0.4499, 0.07], False),
        ("r3l/PendulumSparse-v0", [0.0, 0.0], True),
        ("r3l/PendulumSparse-v0", [0.2, 0.0], False),  # cos 0.980
        ("r3l/AcrobotSparse-v0", [np.pi, 0.0, 0.0, 0.0], True),  # tip height 2
        ("r3l/AcrobotSparse-v0", [np.pi, 0.5, 0.0, 0.0], False),  # 1 + cos(.5) = 1.88
        ("r3l/CartpoleSwingupSparse-v0", [0.0, 0.4, 0.0, 0.0], True),  # cos 0.921
        ("r3l/CartpoleSwingupSparse-v0", [0.0, 0.5, 0.0, 0.0], False),  # cos 0.878
    ],
)
def test_classic_goal_predicates(task_id, state, in_goal):
    assert bool(get_task(task_id).is_goal(np.asarray(state))) == in_goal


def test_mountain_car_goal_step_terminates_with_minus_one():
    env = gym.make("r3l/MountainCarSparse-v0").unwrapped
    env.reset(seed=0)
    _set_classic(env, [0.44, 0.02])
    obs, reward, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
    assert obs[0] >= 0.45 and term and not trunc and reward == -1.0 and info["is_goal"]


@pytest.mark.parametrize(
    "task_id, state, dim",
    [("r3l/PendulumSparse-v0", [0.05, 0.0], 0), ("r3l/CartpoleSwingupSparse-v0", [0.0, 0.05, 0.0, 0.0], 1)],
)
def test_cosine_reward_in_goal_without_termination(task_id, state, dim):
    env = gym.make(task_id).unwrapped
    env.reset(seed=0)
    _set_classic(env, state)
    obs, reward, term, trunc, info = env.step(np.zeros(1, dtype=np.float32))
    assert info["is_goal"] and not term and not trunc
    assert reward == pytest.approx(np.cos(np.float64(obs[dim])), abs=0)
    _set_classic(env, [np.pi] + [0.0] * (len(state) - 1) if dim == 0 else [0.0, np.pi, 0.0, 0.0])
    assert env.step(np.zeros(1, dtype=np.float32))[1] == -1.0


def test_cartpole_rail_arrests_the_cart():
    env = gym.make("r3l/CartpoleSwingupSparse-v0").unwrapped
    env.reset(seed=0)
    _set_classic(env, [2.99, np.pi, 5.0, 0.0])
    for _ in range(20):
        obs, *_ = env.step(np.ones(1, dtype=np.float32))
        assert obs[0] <= 3.0
    assert env.state[0] == 3.0 and env.state[2] <= 1.0  # at the rail, not flying past
    # Leaving the rail again works: push left.
    for _ in range(20):
        obs, *_ = env.step(-np.ones(1, dtype=np.float32))
    assert env.state[0] < 3.0


def test_pendulum_starts_hanging_down():
    env = gym.make("r3l/PendulumSparse-v0")
    for seed in range(200):
        obs, _ = env.reset(seed=seed)
        assert np.cos(obs[0]) <= np.cos(np.pi - 1.0) + 1e-6


def test_reacher_kinematics_match_mujoco():
    env = gym.make("r3l/ReacherSparse-v0").unwrapped
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        for a in random_actions(env.action_space, 10, seed=seed):
            obs = env.step(a)[0]
        # Reacher's step skips the forward pass (it observes joints only): ask for one.
        mujoco.mj_forward(env._sim.model, env._sim.data)
        tip = env._sim.data.body("fingertip").xpos[:2]
        np.testing.assert_allclose(reacher_fingertip(np.float64(obs[0]), np.float64(obs[1])), tip, atol=1e-6)


def test_reacher_inverse_kinematics_reaches_targets():
    spec = get_task("r3l/ReacherSparse-v0")
    rng = np.random.default_rng(0)
    for _ in range(100):
        r, phi = rng.uniform(0.03, 0.2), rng.uniform(-np.pi, np.pi)
        target = np.array([r * np.cos(phi), r * np.sin(phi)])
        for elbow in (-1.0, 1.0):
            q = reacher_inverse_kinematics(target, elbow)
            np.testing.assert_allclose(reacher_fingertip(q[0], q[1]), target, atol=1e-9)
            assert spec.is_goal(np.array([q[0], q[1], *target, 0.0, 0.0]))
    # The goal sampler writes joint angles the agent controls, from the state's target.
    state = np.array([0.0, 0.0, 0.1, 0.1, 0.0, 0.0])
    values = spec.goal_values(state, rng)
    assert spec.goal_dims == (0, 1)
    filled = state.copy()
    filled[list(spec.goal_dims)] = values
    assert spec.is_goal(filled)


def test_fetch_goals_are_far_from_the_gripper():
    env = gym.make("r3l/FetchReachSparse-v0").unwrapped
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        offset = np.abs(obs[10:13].astype(np.float64) - env._sim.initial_gripper_xpos)
        assert np.all(offset >= 0.1 - 1e-6) and np.all(offset <= 0.15 + 1e-6)
        assert np.linalg.norm(obs[0:3] - obs[10:13]) >= 0.1 * np.sqrt(3) - 1e-5
        assert not get_task("r3l/FetchReachSparse-v0").is_goal(obs.astype(np.float64))


def test_fetch_and_hand_goal_predicates():
    fetch = get_task("r3l/FetchReachSparse-v0")
    s = np.zeros(13)
    s[10:13] = [1.3, 0.7, 0.5]
    s[0:3] = [1.3, 0.7, 0.549]
    assert fetch.is_goal(s)
    s[2] = 0.551
    assert not fetch.is_goal(s)
    hand = get_task("r3l/HandReachSparse-v0")
    h = np.zeros(78)
    h[63:78] = np.linspace(0.9, 1.0, 15)
    h[48:63] = h[63:78] + 0.011  # each fingertip 0.019 away
    assert hand.is_goal(h)
    h[48] += 0.01  # one fingertip too far
    assert not hand.is_goal(h)


def test_hand_never_starts_in_its_goal():
    env = gym.make("r3l/HandReachSparse-v0")
    spec = get_task("r3l/HandReachSparse-v0")
    for seed in range(40):
        obs, info = env.reset(seed=seed)
        assert not spec.is_goal(obs.astype(np.float64)) and not info["is_goal"]


def test_goal_samplers_match_the_state_size(task_id):
    spec = get_task(task_id)
    obs, _ = gym.make(task_id).reset(seed=0)
    values = spec.goal_values(obs.astype(np.float64), np.random.default_rng(0))
    assert values.shape == (len(spec.goal_dims),)
    assert np.all(spec.state_low < spec.state_high)


# ----------------------------------------------------------- one definition: batched dynamics
@pytest.mark.parametrize(
    "step, dim",
    [(mountain_car_step, 2), (pendulum_step, 2), (acrobot_step, 4), (cartpole_swingup_step, 4)],
)
def test_dynamics_batched_in_torch_equal_numpy(step, dim):
    rng = np.random.default_rng(0)
    states = rng.uniform(-1, 1, size=(64, dim)) * np.array([1.0, 0.05, 5, 5][:dim])
    actions = rng.uniform(-1, 1, size=(64, 1))
    batched = step(torch.as_tensor(states), torch.as_tensor(actions)).numpy()
    rows = np.stack([step(s, a) for s, a in zip(states, actions)])
    np.testing.assert_allclose(batched, rows, rtol=1e-12, atol=1e-12)
    # The single env's path (a tuple of floats) gives NumPy's bits exactly.
    floats = np.array([step(tuple(s.tolist()), (float(a[0]),)) for s, a in zip(states, actions)])
    np.testing.assert_array_equal(floats, step(states, actions))


# ----------------------------------------------------------- bad input
def test_wrong_size_snapshot_names_expected_and_got():
    env = gym.make("r3l/PendulumSparse-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected a 1-d snapshot of 4 .* shape \(5,\)"):
        env.restore_snapshot(np.zeros(5))


def test_snapshot_from_another_task_is_named():
    mc = gym.make("r3l/MountainCarSparse-v0").unwrapped
    mc.reset(seed=0)
    pend = gym.make("r3l/PendulumSparse-v0").unwrapped
    pend.reset(seed=0)
    with pytest.raises(ValueError, match=r"expected one of r3l/PendulumSparse-v0, got one of r3l/MountainCarSparse-v0"):
        pend.restore_snapshot(mc.save_snapshot())


def test_float32_snapshot_is_refused():
    env = gym.make("r3l/PendulumSparse-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="float64"):
        env.restore_snapshot(env.save_snapshot().astype(np.float32))


def test_torchrl_restore_with_a_bad_snapshot_raises():
    env = make_env("r3l/PendulumSparse-v0")
    td = env.reset()
    other = make_env("r3l/MountainCarSparse-v0").reset()
    td["snapshot"] = other["snapshot"]
    with pytest.raises(ValueError, match="MountainCarSparse"):
        env.reset(td.select("snapshot"), set_state=True)
    with pytest.raises(ValueError, match="needs td"):
        env.reset(td.exclude("snapshot"), set_state=True)


def test_env_without_the_protocol_is_refused_at_construction():
    plain = gym.make("Pendulum-v1")
    with pytest.raises(TypeError, match="missing snapshot_size, save_snapshot, restore_snapshot"):
        make_env(plain)
    with pytest.raises(TypeError, match="missing"):
        SnapshotGymWrapper(plain)


def test_transform_refuses_a_plain_base_env():
    from torchrl.envs import GymEnv, TransformedEnv

    with pytest.raises(TypeError, match="SnapshotGymWrapper"):
        TransformedEnv(GymEnv("r3l/PendulumSparse-v0"), SnapshotTransform())


def test_unknown_task_id():
    with pytest.raises(ValueError, match="unknown task 'r3l/Nope-v0'; known tasks"):
        make_env("r3l/Nope-v0")


def test_a_users_own_env_can_implement_the_protocol():
    class Counter(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)
        action_space = gym.spaces.Box(-1, 1, (1,), np.float32)
        snapshot_size = 1

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.x = 0.0
            return np.array([self.x], np.float32), {}

        def step(self, a):
            self.x += float(a[0])
            return np.array([self.x], np.float32), 0.0, False, False, {}

        def save_snapshot(self):
            return np.array([self.x])

        def restore_snapshot(self, s):
            self.x = float(s[0])
            return np.array([self.x], np.float32)

    env = make_env(Counter())
    check_env_specs(env, seed=0)
    td = env.rollout(3)
    restored = env.reset(td[1]["next"].select("snapshot"), set_state=True)
    assert restored["observation"].item() == td[1]["next", "observation"].item()


def test_package_registers_on_import():
    assert all(t in gym.registry for t in r3l_torchrl.TASK_IDS)
