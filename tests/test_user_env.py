"""A user's own env: float64 states kept exactly, snapshots checked before they reach the tree."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import r3l_torchrl  # noqa: F401  (registers the tasks)
from r3l_torchrl.collectors import R3LCollector
from r3l_torchrl.envs import TaskSpec


def _in_corner(states: np.ndarray) -> np.ndarray:
    return np.all(np.asarray(states)[..., :2] > 0.6, axis=-1)


def _corner(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([0.8, 0.8])


def _reward(states: np.ndarray, in_goal: np.ndarray) -> np.ndarray:
    return np.where(in_goal, 0.0, -1.0)


POINT = TaskSpec(
    id="test/Point64-v0",
    horizon=100,
    state_names=("x", "y"),
    state_low=np.array([-1.0, -1.0]),
    state_high=np.array([1.0, 1.0]),
    goal_dims=(0, 1),
    goal_values=_corner,
    is_goal=_in_corner,
    terminate_at_goal=True,
    reward=_reward,
)


class Point64(gym.Env):
    """A point in [-1, 1]^2 with float64 states (not float32-representable steps)."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
    action_space = gym.spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
    snapshot_size = 3
    task = POINT

    def __init__(self, extra: int = 0) -> None:
        self.extra = extra  # values save_snapshot adds beyond snapshot_size (a bug to catch)
        self.s, self.t = np.zeros(2), 0

    def reset(self, *, seed=None, options=None):
        rng = np.random.default_rng(seed)
        self.s, self.t = np.array([-0.8, -0.8]) + rng.uniform(-0.1, 0.1, 2) / 3, 0
        return self.s.copy(), {}

    def step(self, action):
        self.s = np.clip(self.s + 0.0731 * np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.t += 1
        goal = bool(_in_corner(self.s))
        return self.s.copy(), 0.0 if goal else -1.0, goal, self.t >= 100 and not goal, {"is_goal": goal}

    def save_snapshot(self) -> np.ndarray:
        return np.concatenate([self.s, [self.t], np.zeros(self.extra)])

    def restore_snapshot(self, snapshot: np.ndarray) -> np.ndarray:
        self.s, self.t = np.array(snapshot[:2], dtype=np.float64), int(snapshot[2])
        return self.s.copy()


def _tree_bytes(collector: R3LCollector) -> bytes:
    t = collector.last_tree
    return b"".join(
        np.ascontiguousarray(getattr(t, k)[: len(t)]).tobytes() for k in ("observation", "snapshot", "action", "parent")
    )


def test_a_float64_env_keeps_its_states_exactly_and_resumes_to_the_same_tree(tmp_path):
    whole = R3LCollector(Point64(), n_demos=1, max_runs=1, budget=5000, frames_per_batch=50, seed=3)
    whole.collect()
    assert whole.runs[0].success and whole.last_tree.observation.dtype == np.float64
    demo = whole.demonstrations[0]
    replay = Point64()
    replay.restore_snapshot(demo["snapshot"][0].numpy())
    for action, obs in zip(demo["action"].numpy(), demo["next", "observation"].numpy(), strict=True):
        assert np.abs(replay.step(action)[0] - obs).max() <= 1e-12  # the env's own values
    first = R3LCollector(Point64(), n_demos=1, max_runs=1, budget=5000, frames_per_batch=50, seed=3)
    next(iter(first))
    torch.save(first.state_dict(), tmp_path / "c.pt")
    resumed = R3LCollector(Point64(), n_demos=1, max_runs=1, budget=5000, frames_per_batch=50, seed=3)
    resumed.load_state_dict(torch.load(tmp_path / "c.pt"))
    resumed.collect()
    assert resumed.timesteps == whole.timesteps and _tree_bytes(resumed) == _tree_bytes(whole)


def test_snapshots_are_checked_before_they_reach_the_env_or_the_tree():
    with pytest.raises(ValueError, match=r"save_snapshot\(\) returned shape \(4,\), but its snapshot_size is 3"):
        R3LCollector(Point64(extra=1), n_demos=1)
    env = gym.make("r3l/MountainCarSparse-v0").unwrapped
    env.reset(seed=0)
    snap = env.save_snapshot()
    snap[2] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        env.restore_snapshot(snap)
    snap = env.save_snapshot()
    snap[1] = np.nan  # the step counter
    with pytest.raises(ValueError, match="non-finite"):
        env.restore_snapshot(snap)


def test_r3l_explore_runs_a_users_env_by_module_and_name(tmp_path):
    from tensordict import TensorDict

    from r3l_torchrl.cli import main

    out = tmp_path / "run"
    args = [
        "explore",
        "--env",
        "test_user_env:Point64",
        "--n-demos",
        "2",
        "--budget",
        "100000",
        "--out",
        str(out),
        "--no-progress",
    ]
    assert main(args) == 0
    demos = TensorDict.load_memmap(out / "demos")
    assert demos["observation"].dtype == torch.float64
    env = Point64()
    for run in demos["collector", "traj_ids"].unique():
        demo = demos[demos["collector", "traj_ids"] == run]
        env.restore_snapshot(demo["snapshot"][0].numpy())
        for action, obs in zip(demo["action"].numpy(), demo["next", "observation"].numpy(), strict=True):
            assert np.abs(env.step(action)[0] - obs).max() <= 1e-12
    saved = __import__("json").loads((out / "config.json").read_text())
    assert saved["env"] == "test_user_env:Point64" and saved["task"] == "test/Point64-v0"
    assert main(args) == 0  # the rerun finds its env again from the same flags
    parallel = tmp_path / "parallel"
    assert main([*args[:-3], "--out", str(parallel), "--workers", "2", "--no-progress"]) == 0
    assert (TensorDict.load_memmap(parallel / "demos") == demos).all()


def test_a_task_of_lambdas_is_named_before_workers_start():
    import dataclasses

    from r3l_torchrl.collectors import collect_demonstrations

    local = dataclasses.replace(POINT, is_goal=lambda s: np.all(np.asarray(s) > 0.6, axis=-1))
    with pytest.raises(ValueError, match="TaskSpec's is_goal cannot be pickled"):
        collect_demonstrations(Point64(), task=local, n_demos=1, num_workers=2)


def test_r3l_train_runs_a_users_env_and_resumes(tmp_path):
    import json

    from r3l_torchrl.cli import main

    out = tmp_path / "run"
    args = [
        "train",
        "--env",
        "test_user_env:Point64",
        "--total-timesteps",
        "6000",
        "--n-demos",
        "2",
        "--bc-steps",
        "100",
        "--num-envs",
        "10",
        "--eval-every",
        "1",
        "--eval-episodes",
        "4",
        "--wandb",
        "disabled",
        "--no-progress",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "test/Point64-v0" and summary["exploration"]["demos"] == 2
    assert summary["pretrain"]["eval_success_rate"] > 0  # BC on the demonstrations reaches the corner
    assert json.loads((out / "config.json").read_text())["env"] == "test_user_env:Point64"
    assert main(["train", "--resume", str(out), "--total-timesteps", "8000"]) == 0  # finds its env again
    assert main(["eval", str(out), "--episodes", "4"]) == 0


def test_a_snapshot_handed_to_a_users_env_is_checked_first():
    from r3l_torchrl.envs import make_env

    env = make_env(Point64())
    td = env.reset()
    td["snapshot"] = torch.tensor([0.1, 0.2, float("nan")], dtype=torch.float64)
    with pytest.raises(ValueError, match=r"handed to Point64.restore_snapshot has non-finite values at \[2\]"):
        env.reset(td.select("snapshot"), set_state=True)
