"""The MuJoCo sparse tasks' shared plumbing (:class:`MujocoTask`), and Reacher (Fetch
Reach and Hand Reach, gymnasium-robotics' tasks, are in :mod:`r3l_torchrl.envs.robotics`).

Each task holds its simulator (gymnasium's ``ReacherEnv``, gymnasium-robotics'
``MujocoFetchReachEnv`` / ``MujocoHandReachEnv``) by composition and steps it with
the calls the simulator's own ``step`` makes (Reacher: those that change the state,
without gymnasium's checks and its contact-force pass, which nothing here reads), then
reads the flat state of Appendix C. A snapshot stores MuJoCo's full integration state
(``mjSTATE_INTEGRATION``: time, positions, velocities, actuation, controls, applied
forces, mocap, warm start) plus the goal where the goal lives outside the physics.

Bounds were measured with ``python benchmarks/measure_bounds.py`` (random-action
rollouts from start states; the range seen, widened by a margin); they are about what
the agent can move (the authors' +-200 rad/s Reacher velocity bounds and target-only
goal dimensions were their mistake 3).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from r3l_torchrl.envs.base import SparseTaskEnv
from r3l_torchrl.envs.classic import wrap_angle
from r3l_torchrl.envs.tasks import HindsightGoal, TaskSpec, register_task, sparse_reward

__all__ = ["MujocoTask", "ReacherSparseEnv", "reacher_fingertip", "reacher_inverse_kinematics"]

_STATE_KIND = mujoco.mjtState.mjSTATE_INTEGRATION
PI = math.pi


class MujocoTask(SparseTaskEnv):
    """Snapshots and reset plumbing shared by the MuJoCo tasks."""

    goal_size: int = 0  # goal entries stored beside the MuJoCo state
    #: The simulator, a gymnasium MuJoCo env, unwrapped: its ``model``, ``data``, ``goal``
    #: and private step methods are read directly, and gym.Env's type has none of them.
    _sim: Any

    def __init__(self) -> None:
        self._sim = self._make_sim()
        self._mj_size = mujoco.mj_stateSize(self._sim.model, _STATE_KIND)
        super().__init__()
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=self._sim.action_space.shape, dtype=np.float32)
        d = self.task.state_dim
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(d,), dtype=np.float32)

    def _make_sim(self) -> gym.Env:
        raise NotImplementedError

    def _advance(self, action: np.ndarray) -> None:
        """The simulator's own step calls (without its observation and reward)."""
        raise NotImplementedError

    #: Whether the step or the observation reads quantities MuJoCo derives from the
    #: state (site and body positions: Fetch's mocap action and gripper position, the
    #: Hand's fingertips). Then forward passes compute them after every step and
    #: before a step from a restored state; a task that reads neither skips both.
    reads_derived: bool = True

    def _physics_step(self, action: np.ndarray) -> None:
        self._advance(action)
        # After mj_step, site positions are those computed before the last
        # integration (gymnasium-robotics reads fingertips one substep stale). A
        # forward pass makes the observation a function of the state, which is what
        # a restored snapshot returns; it changes no state the next step reads.
        if self.reads_derived:
            mujoco.mj_forward(self._sim.model, self._sim.data)

    def _physics_reset(self, rng: np.random.Generator) -> None:
        self._sim.reset(seed=int(rng.integers(2**31 - 1)))

    def _physics_state_size(self) -> int:
        return self._mj_size + self.goal_size

    def _physics_state(self) -> np.ndarray:
        out = np.empty(self._physics_state_size(), dtype=np.float64)
        mujoco.mj_getState(self._sim.model, self._sim.data, out[: self._mj_size], _STATE_KIND)
        if self.goal_size:
            goal = np.asarray(self._sim.goal)
            if goal.shape != (self.goal_size,):
                raise RuntimeError(
                    f"{self.task_id} has no goal yet (shape {goal.shape}): "
                    "reset the env before saving or changing its state"
                )
            out[self._mj_size :] = goal
        return out

    def _set_physics_state(self, payload: np.ndarray, observe: bool = True) -> None:
        model, data = self._sim.model, self._sim.data
        mujoco.mj_setState(model, data, np.ascontiguousarray(payload[: self._mj_size]), _STATE_KIND)
        if observe or self.reads_derived:
            mujoco.mj_forward(model, data)
        if self.goal_size:
            self._sim.goal = payload[self._mj_size :].copy()

    def close(self) -> None:
        self._sim.close()


# --------------------------------------------------------------------------- Reacher
REACHER_LINKS = (0.1, 0.11)  # arm link, then forearm up to the fingertip (reacher.xml)


def reacher_fingertip(theta0: np.ndarray, theta1: np.ndarray) -> np.ndarray:
    """Forward kinematics of the two-link Reacher: fingertip ``[..., 2]`` in the plane."""
    l1, l2 = REACHER_LINKS
    return np.stack(
        [
            l1 * np.cos(theta0) + l2 * np.cos(theta0 + theta1),
            l1 * np.sin(theta0) + l2 * np.sin(theta0 + theta1),
        ],
        -1,
    )


def reacher_inverse_kinematics(target: np.ndarray, elbow: float = 1.0) -> np.ndarray:
    """Closed-form two-link inverse kinematics: joint angles putting the fingertip on ``target``.

    Args:
        target: ``[..., 2]`` planar target.
        elbow: +1 or -1, which of the two solutions.

    Targets out of reach get the nearest reachable configuration (the cosine is
    clipped); the elbow angle is limited to the joint's range of +-3 rad.
    """
    l1, l2 = REACHER_LINKS
    x, y = target[..., 0], target[..., 1]
    c2 = np.clip((x**2 + y**2 - l1**2 - l2**2) / (2 * l1 * l2), -1.0, 1.0)
    theta1 = np.clip(elbow * np.arccos(c2), -3.0, 3.0)
    theta0 = np.arctan2(y, x) - np.arctan2(l2 * np.sin(theta1), l1 + l2 * np.cos(theta1))
    return np.stack([wrap_angle(theta0), theta1], -1)


def _reacher_goal(states: np.ndarray) -> np.ndarray:
    l1, l2 = REACHER_LINKS
    if states.ndim == 1:  # one state (every env step): Python floats, 8x faster
        th0, th1, tx, ty = states[:4].tolist()
        dx = l1 * math.cos(th0) + l2 * math.cos(th0 + th1) - tx
        dy = l1 * math.sin(th0) + l2 * math.sin(th0 + th1) - ty
        # (NumPy's cos, sin: the same bits here; a NumPy bool, as the batched branch's 0-d)
        return np.bool_(dx * dx + dy * dy < 0.01**2)  # type: ignore[return-value]
    th0, th01 = states[..., 0], states[..., 0] + states[..., 1]
    dx = l1 * np.cos(th0) + l2 * np.cos(th01) - states[..., 2]
    dy = l1 * np.sin(th0) + l2 * np.sin(th01) - states[..., 3]
    return dx * dx + dy * dy < 0.01**2


def _reacher_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return reacher_inverse_kinematics(np.asarray(state[2:4]), elbow=rng.choice([-1.0, 1.0]))


REACHER_TARGET_RADIUS = 0.2  # gymnasium draws targets uniformly in this disc


def _reacher_targets(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` targets uniform in the disc, as gymnasium's reset draws them."""
    r = REACHER_TARGET_RADIUS * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(-PI, PI, size=n)
    return np.stack([r * np.cos(a), r * np.sin(a)], -1)


register_task(
    TaskSpec(
        id="r3l/ReacherSparse-v0",
        horizon=50,
        state_names=("theta_0", "theta_1", "target_x", "target_y", "theta_0_dot", "theta_1_dot"),
        # Velocities: uniform-random actions reach about +-37 and +-31 rad/s in an
        # episode; bang-bang reaches 126, which sampling need not cover.
        state_low=np.array([-PI, -PI, -0.2, -0.2, -40.0, -40.0]),
        state_high=np.array([PI, PI, 0.2, 0.2, 40.0, 40.0]),
        goal_dims=(0, 1),
        static_dims=(2, 3),
        goal_values=_reacher_goal_values,
        is_goal=_reacher_goal,
        terminate_at_goal=True,
        reward=sparse_reward,
        goal_text="fingertip (forward kinematics) within 0.01 of the target (terminates)",
        reward_text="-1 per step",
        hidden_sizes=(128, 128, 128, 128),
        activation="relu",
        velocity_dims=(4, 5),
        hindsight=HindsightGoal(dims=(2, 3), sample=_reacher_targets),
    )
)


class ReacherSparseEnv(MujocoTask):
    """Sparse Reacher on gymnasium's Reacher-v5 model (frame skip 2, dt 0.02).

    State ``[theta_0, theta_1, target_x, target_y, theta_0_dot, theta_1_dot]``;
    ``theta_0`` (an unlimited hinge) wrapped to ``[-pi, pi)``, ``theta_1`` as the joint
    reports it (limited to +-3 rad, softly). Start as gymnasium: joints +-0.1 rad, target uniform in
    the disc of radius 0.2, joint velocities +-0.005.
    """

    task_id = "r3l/ReacherSparse-v0"

    def _make_sim(self) -> gym.Env:
        from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

        return ReacherEnv()

    reads_derived = False  # joint positions and velocities, and ctrl: state only

    def _advance(self, action: np.ndarray) -> None:
        # ReacherEnv.do_simulation's state changes, without its checks and its
        # mj_rnePostConstraint (contact forces: not state, and not observed here).
        sim = self._sim
        sim.data.ctrl[:] = action
        mujoco.mj_step(sim.model, sim.data, nstep=sim.frame_skip)

    def _observe(self) -> np.ndarray:
        qpos, qvel = self._sim.data.qpos, self._sim.data.qvel
        return np.array(
            [wrap_angle(qpos[0]), qpos[1], qpos[2], qpos[3], qvel[0], qvel[1]],
            dtype=np.float32,
        )

    def relabel_snapshot(self, snapshot: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """``snapshot`` with the target at ``goal`` (hindsight relabelling).

        The target is two unactuated slide joints without contacts, so moving it changes
        nothing else the simulation computes: a path replayed from a relabelled snapshot
        moves the arm exactly as before. The simulator's current state is kept.

        Raises:
            ValueError: a snapshot of another task, or a goal outside the target disc.
        """
        goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        if goal.shape != (2,) or not np.hypot(*goal) <= REACHER_TARGET_RADIUS + 1e-9:
            raise ValueError(
                f"a Reacher target is 2 numbers within {REACHER_TARGET_RADIUS} of the origin, got {goal.tolist()}"
            )
        steps, payload = self._layout.unpack(snapshot)
        current = self._physics_state()
        try:
            self._set_physics_state(payload)
            self._sim.data.qpos[2:4] = goal
            self._sim.data.qvel[2:4] = 0.0
            mujoco.mj_forward(self._sim.model, self._sim.data)
            return self._layout.pack(steps, self._physics_state())
        finally:
            self._set_physics_state(current)
