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

__all__ = ["TASK_IDS", "__version__"]
