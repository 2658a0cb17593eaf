"""R3L (Rapidly Randomly-exploring Reinforcement Learning) for TorchRL.

``import r3l_torchrl`` registers the seven sparse tasks with gymnasium
(``r3l/MountainCarSparse-v0`` and the rest; see :data:`TASK_IDS`).
"""

from __future__ import annotations

from r3l_torchrl.envs.registration import ENTRY_POINTS, register_envs

__version__ = "0.1.0"

register_envs()

#: The ids of the seven sparse tasks, in the paper's order.
TASK_IDS: tuple[str, ...] = tuple(ENTRY_POINTS)

__all__ = ["TASK_IDS", "__version__", "load_policy"]


def __getattr__(name: str):  # (PEP 562: the heavy parts are imported on first use)
    if name == "load_policy":
        from r3l_torchrl.train.policy import load_policy

        return load_policy
    raise AttributeError(f"module 'r3l_torchrl' has no attribute {name!r}")
