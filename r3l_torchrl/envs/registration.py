"""Registers the seven sparse tasks with gymnasium (done on ``import r3l_torchrl``)."""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENTRY_POINTS", "register_envs"]

#: gymnasium id -> entry point. No ``max_episode_steps``: each env counts its own
#: steps toward the horizon, so the counter is part of its snapshot.
ENTRY_POINTS: dict[str, str] = {
    "r3l/MountainCarSparse-v0": "r3l_torchrl.envs.classic:MountainCarSparseEnv",
    "r3l/PendulumSparse-v0": "r3l_torchrl.envs.classic:PendulumSparseEnv",
    "r3l/AcrobotSparse-v0": "r3l_torchrl.envs.classic:AcrobotSparseEnv",
    "r3l/CartpoleSwingupSparse-v0": "r3l_torchrl.envs.classic:CartpoleSwingupSparseEnv",
    "r3l/ReacherSparse-v0": "r3l_torchrl.envs.mujoco_tasks:ReacherSparseEnv",
    "r3l/FetchReachSparse-v0": "r3l_torchrl.envs.robotics:FetchReachSparseEnv",
    "r3l/HandReachSparse-v0": "r3l_torchrl.envs.robotics:HandReachSparseEnv",
}


def register_envs() -> None:
    """Registers every task id with gymnasium; calling it again is harmless."""
    for env_id, entry_point in ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)
