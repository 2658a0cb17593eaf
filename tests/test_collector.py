"""R3LCollector: TorchRL's collector protocol, valid demonstrations, exact resume."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import replay_demo
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from r3l_torchrl.collectors import R3LCollector
from r3l_torchrl.envs import make_env

MC = "r3l/MountainCarSparse-v0"
KEYS = [
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("collector", "traj_ids"),
    "snapshot",
]


def test_is_a_torchrl_collector_honouring_frames_per_batch_and_total_frames():
    c = R3LCollector(MC, frames_per_batch=128, total_frames=600, n_demos=5, budget=5000, seed=0)
    assert isinstance(c, BaseCollector) and len(c) == 5
    sizes = []
    for batch in c:
        sizes.append(batch.shape[0])
        for key in KEYS:
            assert key in batch.keys(True), key
        assert batch["next", "reward"].shape == (batch.shape[0], 1)
    assert sizes == [128, 128, 128, 128, 88]
    c.shutdown()


def test_batches_are_tree_transitions():
    c = R3LCollector(MC, frames_per_batch=300, n_demos=1, budget=5000, seed=2)
    batches = list(c)
    data = torch.cat(batches)
    tree = c.last_tree
    assert data.shape[0] == len(tree) - 1  # every node but the root, once
    node, parent = data["tree", "node"].numpy(), data["tree", "parent"].numpy()
    np.testing.assert_array_equal(data["observation"].numpy(), tree.observation[parent])
    np.testing.assert_array_equal(data["next", "observation"].numpy(), tree.observation[node])
    np.testing.assert_array_equal(data["next", "snapshot"].numpy(), tree.snapshot[node])


@pytest.mark.parametrize(
    "task_id, options",
    [
        (MC, {}),
        ("r3l/PendulumSparse-v0", {}),
        ("r3l/ReacherSparse-v0", {}),
        ("r3l/ReacherSparse-v0", {"goal_connect": 3}),
        ("r3l/ReacherSparse-v0", {"goal_subspace": True, "goal_lookahead": 1.0}),
        # the README's fast Reacher setting
        ("r3l/ReacherSparse-v0", {"goal_subspace": True, "goal_lookahead": 1.0, "expand_batch": 32}),
    ],
)
def test_every_demonstration_replays_and_reaches_the_goal(task_id, options):
    c = R3LCollector(task_id, frames_per_batch=1000, n_demos=3, budget=20_000, seed=0, **options)
    demos = c.collect()
    assert len(demos) == 3
    assert len({int(d["collector", "traj_ids"][0]) for d in demos}) == 3
    starts = [d["observation"][0] for d in demos]
    assert not torch.equal(starts[0], starts[1])  # different start states
    task = c.task
    for demo in demos:
        assert demo["observation"].dtype == torch.float32  # the env's own space
        replay_demo(demo, task_id)
        last = demo["next", "observation"][-1].double().numpy()
        assert task.is_goal(last) and bool(demo["next", "is_goal"][-1])


def test_hand_reach_demonstrations_of_the_residual_policy_replay():
    # The residual policy with goal_tries (Hand Reach's setting): node actions, the rest
    # action at the root and the retired nodes all stay inside the planner; what comes
    # out must replay as any demonstration does.
    task_id = "r3l/HandReachSparse-v0"
    c = R3LCollector(
        task_id,
        frames_per_batch=5000,
        n_demos=1,
        budget=10_000,
        seed=0,
        local_policy="residual",
        goal_subspace=True,
        goal_tries=10,
    )
    demos = c.collect()
    assert len(demos) == 1 and c.runs[0].success
    replay_demo(demos[0], task_id)
    assert c.task.is_goal(demos[0]["next", "observation"][-1].double().numpy())


def test_demonstrations_go_into_the_replay_buffer():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=32)
    c = R3LCollector(MC, frames_per_batch=500, n_demos=2, budget=5000, seed=0, replay_buffer=rb)
    outs = list(c)
    assert all(o is None for o in outs)
    assert len(rb) == sum(d.shape[0] for d in c.demonstrations)
    sample = rb.sample()
    assert sample["action"].shape == (32, 1)


def test_resumed_collector_continues_exactly_as_the_uninterrupted_one():
    kw = dict(frames_per_batch=200, n_demos=3, budget=5000, seed=4)
    a = R3LCollector("r3l/PendulumSparse-v0", **kw)
    it = iter(a)
    for _ in range(3):
        next(it)
    state = a.state_dict()
    rest_a = list(it)
    b = R3LCollector("r3l/PendulumSparse-v0", **kw)
    b.load_state_dict(state)
    rest_b = list(b)
    assert len(rest_a) == len(rest_b) > 0
    for x, y in zip(rest_a, rest_b):
        assert (x == y).all()
    assert [r.timesteps for r in a.runs] == [r.timesteps for r in b.runs]
    for da, db in zip(a.demonstrations, b.demonstrations):
        assert (da == db).all()


def test_random_local_policy_and_set_seed():
    c = R3LCollector(MC, frames_per_batch=1000, n_demos=1, budget=20_000, local_policy="random", seed=0)
    assert c.set_seed(7) == 7
    c.collect()
    assert c.runs[0].seed == 7 and c.runs[0].success


def test_built_from_a_torchrl_env():
    c = R3LCollector(make_env(MC), frames_per_batch=500, n_demos=1, budget=5000, seed=0)
    assert c.collect() and c.update_policy_weights_() is None


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"p_g": -0.1}, ValueError, r"p_g .* \[0, 1\]"),
        ({"budget": 0}, ValueError, "budget must be a positive"),
        ({"frames_per_batch": 0}, ValueError, "frames_per_batch"),
        ({"local_policy": "greedy"}, ValueError, "local_policy"),
        ({"goal_connect": -2}, ValueError, "goal_connect must be an integer >= 0"),
        ({"goal_connect": 2, "expand_batch": 8}, ValueError, "goal_connect needs expand_batch 1"),
        ({"goal_lookahead": 1.0}, ValueError, "goal_lookahead needs goal_subspace=True"),
        ({"goal_subspace": True, "goal_lookahead": -1.0}, ValueError, "goal_lookahead must be a finite number >= 0"),
        ({"goal_tries": 3}, ValueError, "goal_tries needs goal_subspace=True"),
        ({"goal_subspace": True, "goal_tries": -3}, ValueError, "goal_tries must be an integer >= 0"),
        ({"goal_subspace": True, "goal_tries": 3, "expand_batch": 4}, ValueError, "goal_tries needs expand_batch 1"),
        ({"hindsight": -1}, ValueError, "hindsight must be an integer >= 0"),
        ({"hindsight": 5}, ValueError, "MountainCarSparse-v0 keeps no goal in its state"),
    ],
)
def test_bad_settings_fail_before_any_step(kwargs, error, match):
    with pytest.raises(error, match=match):
        R3LCollector(MC, **kwargs)


def test_env_without_snapshots_is_refused():
    with pytest.raises(TypeError, match="does not implement the snapshot protocol"):
        R3LCollector(gym.make("Pendulum-v1"), task="r3l/PendulumSparse-v0")
