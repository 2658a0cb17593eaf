"""The gymnasium-robotics sparse tasks: Fetch Reach and Hand Reach.

Each holds its simulator (``MujocoFetchReachEnv`` / ``MujocoHandReachEnv``) by
composition through :class:`~r3l_torchrl.envs.mujoco_tasks.MujocoTask`, steps it with
the calls its own ``step`` makes and reads the flat state of Appendix C with the goal
appended; a snapshot stores MuJoCo's integration state plus the goal. Bounds: see
:mod:`r3l_torchrl.envs.mujoco_tasks`.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from r3l_torchrl.envs.mujoco_tasks import MujocoTask
from r3l_torchrl.envs.tasks import TaskSpec, register_task, sparse_reward

__all__ = ["FetchReachSparseEnv", "HandReachSparseEnv"]


def _quiet_robotics_import() -> None:
    """gymnasium-robotics 1.4.2 prints a notice about its Adroit envs' rewards on import
    (through farama_notifications); none of this package's tasks is an Adroit env."""
    try:
        import farama_notifications

        farama_notifications.notifications.pop("gymnasium_robotics", None)
    except ImportError:
        pass


# --------------------------------------------------------------------------- Fetch Reach
FETCH_GOAL_OFFSET = (0.1, 0.15)  # per-axis |goal - initial gripper| range


def _fetch_goal(states: np.ndarray) -> np.ndarray:
    return np.linalg.norm(states[..., 0:3] - states[..., 10:13], axis=-1) < 0.05


def _fetch_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.asarray(state[10:13], dtype=np.float64).copy()


_FETCH_NAMES = (
    "grip_x",
    "grip_y",
    "grip_z",
    "finger_l",
    "finger_r",
    "grip_vx",
    "grip_vy",
    "grip_vz",
    "finger_vl",
    "finger_vr",
    "goal_x",
    "goal_y",
    "goal_z",
)
_FETCH_CENTRE = np.array([1.3419, 0.7491, 0.5347])  # initial gripper position

# Gripper: uniform-random actions move it about +-0.3 from its start (x, y) and over
# the table (z); fingers are blocked in FetchReach; velocities are per-step
# displacements. Goals lie within +-0.15 of the initial gripper position.
register_task(
    TaskSpec(
        id="r3l/FetchReachSparse-v0",
        horizon=50,
        state_names=_FETCH_NAMES,
        state_low=np.concatenate(
            [_FETCH_CENTRE[:2] - 0.3, [0.40], [-0.01, -0.01], [-0.04] * 3, [-0.03, -0.03], _FETCH_CENTRE - 0.15]
        ),
        state_high=np.concatenate(
            [_FETCH_CENTRE[:2] + 0.3, [0.85], [0.01, 0.01], [0.04] * 3, [0.03, 0.03], _FETCH_CENTRE + 0.15]
        ),
        goal_dims=(0, 1, 2),
        static_dims=(3, 4, 8, 9, 10, 11, 12),  # blocked fingers, and the goal
        goal_values=_fetch_goal_values,
        is_goal=_fetch_goal,
        terminate_at_goal=True,
        reward=sparse_reward,
        goal_text=(
            "gripper within 0.05 of the goal; goal = initial gripper + U(0.1, 0.15) per axis, random sign (terminates)"
        ),
        reward_text="-1 per step",
        hidden_sizes=(128, 128, 128, 128),
        velocity_dims=(5, 6, 7, 8, 9),
    )
)


class _RoboticsTask(MujocoTask):
    """A gymnasium-robotics task (Fetch, Hand): the robot's step, and its observation with
    the goal appended."""

    def _advance(self, action: np.ndarray) -> None:
        sim = self._sim
        sim._set_action(action)
        sim._mujoco_step(action)
        sim._step_callback()

    def _observe(self) -> np.ndarray:
        obs = self._sim._get_obs()["observation"]
        return np.concatenate([obs, self._sim.goal]).astype(np.float32)


class FetchReachSparseEnv(_RoboticsTask):
    """Sparse Fetch Reach: gymnasium-robotics FetchReach-v4 with far goals, flat 13-d state.

    State: the 10-d Fetch observation (gripper position, finger positions, gripper
    velocity, finger velocities) then the 3-d goal. Goals are the initial gripper
    position plus U(0.1, 0.15) per axis with a random sign (the paper's "only far
    goals"), drawn from this env's seeded generator.
    """

    task_id = "r3l/FetchReachSparse-v0"
    goal_size = 3

    def _make_sim(self) -> gym.Env:
        _quiet_robotics_import()
        from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv

        return MujocoFetchReachEnv()

    def _physics_reset(self, rng: np.random.Generator) -> None:
        super()._physics_reset(rng)
        low, high = FETCH_GOAL_OFFSET
        offset = rng.uniform(low, high, size=3) * rng.choice([-1.0, 1.0], size=3)
        self._sim.goal = self._sim.initial_gripper_xpos[:3] + offset


# --------------------------------------------------------------------------- Hand Reach
def _hand_goal(states: np.ndarray) -> np.ndarray:
    tips = states[..., 48:63].reshape(*states.shape[:-1], 5, 3)
    goal = states[..., 63:78].reshape(*states.shape[:-1], 5, 3)
    return np.all(np.linalg.norm(tips - goal, axis=-1) < 0.02, axis=-1)


def _hand_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.asarray(state[63:78], dtype=np.float64).copy()


_HAND_NAMES = tuple(
    [f"qpos_{i}" for i in range(24)]
    + [f"qvel_{i}" for i in range(24)]
    + [f"tip{f}_{c}" for f in range(5) for c in "xyz"]
    + [f"goal{f}_{c}" for f in range(5) for c in "xyz"]
)
# Joint positions: the model's joint ranges (``model.jnt_range``) widened by 0.05 for
# the soft limits; velocities: uniform-random actions reach about +-9 (one joint 13.5);
# fingertips and their targets stay inside one box.
# Joint-limit tables, twelve to a row, kept out of the formatter's one-per-line layout.
# fmt: off
_HAND_QPOS_LOW = np.array([
    -0.489, -0.698, -0.349, 0.0, 0.0, 0.0, -0.349, 0.0, 0.0, 0.0, -0.349, 0.0,
    0.0, 0.0, 0.0, -0.349, 0.0, 0.0, 0.0, -1.047, 0.0, -0.209, -0.524, -1.571,
]) - 0.05
_HAND_QPOS_HIGH = np.array([
    0.14, 0.489, 0.349, 1.571, 1.571, 1.571, 0.349, 1.571, 1.571, 1.571, 0.349, 1.571,
    1.571, 1.571, 0.785, 0.349, 1.571, 1.571, 1.571, 1.047, 1.222, 0.209, 0.524, 0.0,
]) + 0.05
# fmt: on
_HAND_VEL = 12.0
_HAND_TIP_LOW = np.array([0.85, 0.75, 0.0])
_HAND_TIP_HIGH = np.array([1.16, 1.01, 0.30])

register_task(
    TaskSpec(
        id="r3l/HandReachSparse-v0",
        horizon=50,
        state_names=_HAND_NAMES,
        state_low=np.concatenate([_HAND_QPOS_LOW, [-_HAND_VEL] * 24, np.tile(_HAND_TIP_LOW, 10)]),
        state_high=np.concatenate([_HAND_QPOS_HIGH, [_HAND_VEL] * 24, np.tile(_HAND_TIP_HIGH, 10)]),
        goal_dims=tuple(range(48, 63)),
        static_dims=tuple(range(63, 78)),
        goal_values=_hand_goal_values,
        is_goal=_hand_goal,
        terminate_at_goal=True,
        reward=sparse_reward,
        goal_text="every fingertip within 0.02 of its target (terminates)",
        reward_text="-1 per step",
        hidden_sizes=(128, 128, 128, 128),
        velocity_dims=tuple(range(24, 48)),
    )
)


class HandReachSparseEnv(_RoboticsTask):
    """Sparse Hand Reach: gymnasium-robotics HandReach-v3, flat 78-d state.

    State: the 63-d observation (24 joint positions, 24 joint velocities, 5 fingertip
    positions) then the 15-d goal (5 fingertip targets, sampled as gymnasium-robotics
    does: thumb and one finger meet). Goal: every fingertip within 0.02 of its target.
    gymnasium-robotics keeps the start's own fingertip positions as the goal in 10% of
    resets; such a goal is met before any step, so it is drawn again.
    """

    task_id = "r3l/HandReachSparse-v0"
    goal_size = 15

    def _physics_reset(self, rng: np.random.Generator) -> None:
        super()._physics_reset(rng)
        while self.task.is_goal(self._observe().astype(np.float64)):
            self._sim.goal = self._sim._sample_goal().copy()

    def rest_action(self) -> np.ndarray:
        """The action that holds the hand where it stands.

        Hand Reach's actions are absolute targets of the position actuators, mapped
        linearly from ``[-1, 1]`` onto each actuator's control range. This is each
        actuator's current length (joint angle, or tendon for the coupled joints) in
        those units, clipped to the bounds. Action 0 is the middle of every range
        instead, a pose of its own.
        """
        model, data = self._sim.model, self._sim.data
        low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
        action = (data.actuator_length - (low + high) / 2) / ((high - low) / 2)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def _make_sim(self) -> gym.Env:
        _quiet_robotics_import()
        from gymnasium_robotics.envs.shadow_dexterous_hand.reach import MujocoHandReachEnv

        return MujocoHandReachEnv()
