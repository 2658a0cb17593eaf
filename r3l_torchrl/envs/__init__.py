"""The sparse tasks, their snapshot protocol and their TorchRL envs."""

from __future__ import annotations

from r3l_torchrl.envs.factory import make_env, make_rl_env
from r3l_torchrl.envs.snapshot import (
    SnapshotEnv,
    SnapshotLayout,
    check_snapshot_env,
    missing_snapshot_methods,
    step_from_function,
)
from r3l_torchrl.envs.tasks import TASKS, TaskSpec, get_task
from r3l_torchrl.envs.transforms import SnapshotGymWrapper, SnapshotTransform

# Importing the task modules registers their TaskSpecs.
from r3l_torchrl.envs import classic as _classic  # noqa: E402,F401  isort: skip
from r3l_torchrl.envs import mujoco_tasks as _mujoco_tasks  # noqa: E402,F401  isort: skip

__all__ = [
    "TASKS",
    "SnapshotEnv",
    "SnapshotGymWrapper",
    "SnapshotLayout",
    "SnapshotTransform",
    "TaskSpec",
    "check_snapshot_env",
    "get_task",
    "make_env",
    "make_rl_env",
    "missing_snapshot_methods",
    "step_from_function",
]
