"""The classic-control sparse tasks: MountainCar, Pendulum, Acrobot, Cartpole Swingup.

The dynamics are pure functions of ``(state [..., d], action [..., 1]) -> next state``,
written once for NumPy and PyTorch arrays alike (batched over leading dimensions), so
the single gymnasium env and any batched simulator step the same equations. All
physics is ``float64``; observations are the state cast to ``float32``.

Constants and equations are those of gymnasium's classic-control envs (MountainCar
Continuous, Pendulum, Acrobot "book" dynamics with RK4, CartPole with Euler
integration); Appendix C of the paper and the authors' code change them as noted.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from r3l_torchrl.envs.base import SparseTaskEnv
from r3l_torchrl.envs.tasks import TaskSpec, register_task, sparse_reward

__all__ = [
    "AcrobotSparseEnv",
    "CartpoleSwingupSparseEnv",
    "MountainCarSparseEnv",
    "PendulumSparseEnv",
    "acrobot_step",
    "cartpole_swingup_step",
    "mountain_car_step",
    "pendulum_step",
    "wrap_angle",
]

PI = math.pi


class _Scalar:
    """The namespace of one state given as a tuple of Python floats (the single env's path).

    NumPy's per-element overhead on 0-d arrays made one Acrobot step (4 RK4 stages)
    many times dearer than on floats (``docs/performance.md``). Results are the
    same bits as the ``float64`` array path (the same IEEE operations in the same
    order; ``math.cos``/``sin`` equal NumPy's): the tests check it.
    """

    cos = staticmethod(math.cos)
    sin = staticmethod(math.sin)

    @staticmethod
    def clip(x: float, low: float, high: float) -> float:
        return min(max(x, low), high)

    @staticmethod
    def where(cond: bool, a: Any, b: Any) -> Any:
        return a if cond else b

    @staticmethod
    def stack(values: list, axis: int) -> tuple:
        return tuple(values)


def _xp(x: Any) -> Any:
    """The namespace of ``x``: ``torch`` for tensors, :class:`_Scalar` for a tuple of
    floats, ``numpy`` otherwise."""
    if isinstance(x, tuple):
        return _Scalar
    if type(x).__module__.startswith("torch"):
        import torch

        return torch
    return np


def _cols(x: Any, n: int) -> tuple:
    """The ``n`` components of a state (``x[..., i]``; a tuple is its own components)."""
    return x if isinstance(x, tuple) else tuple(x[..., i] for i in range(n))


def wrap_angle(x: Any) -> Any:
    """Wraps angles to ``[-pi, pi)``."""
    return (x + PI) % (2 * PI) - PI


# --------------------------------------------------------------------------- MountainCar
def mountain_car_step(state: Any, action: Any) -> Any:
    """MountainCarContinuous dynamics: state ``[position, velocity]``, force in [-1, 1]."""
    xp = _xp(state)
    pos, vel = _cols(state, 2)
    force = xp.clip(_cols(action, 1)[0], -1.0, 1.0)
    vel = xp.clip(vel + force * 0.0015 - 0.0025 * xp.cos(3.0 * pos), -0.07, 0.07)
    pos = xp.clip(pos + vel, -1.2, 0.6)
    vel = xp.where((pos == -1.2) & (vel < 0), vel * 0.0, vel)
    return xp.stack([pos, vel], -1)


def _mc_goal(states: np.ndarray) -> np.ndarray:
    return states[..., 0] >= 0.45


def _mc_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([0.47])


register_task(
    TaskSpec(
        id="r3l/MountainCarSparse-v0",
        horizon=200,
        state_names=("position", "velocity"),
        state_low=np.array([-1.2, -0.07]),
        state_high=np.array([0.6, 0.07]),
        goal_dims=(0,),
        goal_values=_mc_goal_values,
        is_goal=_mc_goal,
        terminate_at_goal=True,
        reward=sparse_reward,
        goal_text="position >= 0.45 (terminates)",
        reward_text="-1 per step",
        velocity_dims=(1,),
    )
)


# --------------------------------------------------------------------------- Pendulum
def pendulum_step(state: Any, action: Any) -> Any:
    """Pendulum dynamics (g 10, m 1, l 1, dt 0.05): state ``[theta, theta_dot]``, 0 upright."""
    xp = _xp(state)
    th, thdot = _cols(state, 2)
    u = xp.clip(_cols(action, 1)[0], -2.0, 2.0)
    thdot = xp.clip(thdot + (15.0 * xp.sin(th) + 3.0 * u) * 0.05, -8.0, 8.0)
    th = wrap_angle(th + thdot * 0.05)
    return xp.stack([th, thdot], -1)


def _pendulum_goal(states: np.ndarray) -> np.ndarray:
    return np.cos(states[..., 0]) > 0.99


def _pendulum_reward(states: np.ndarray, in_goal: np.ndarray) -> np.ndarray:
    return np.where(in_goal, np.cos(states[..., 0]), -1.0)


def _pendulum_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([0.0])


register_task(
    TaskSpec(
        id="r3l/PendulumSparse-v0",
        horizon=100,
        state_names=("theta", "theta_dot"),
        state_low=np.array([-PI, -8.0]),
        state_high=np.array([PI, 8.0]),
        goal_dims=(0,),
        goal_values=_pendulum_goal_values,
        is_goal=_pendulum_goal,
        terminate_at_goal=False,
        reward=_pendulum_reward,
        goal_text="cos(theta) > 0.99 (no termination)",
        reward_text="cos(theta) in the goal set, else -1",
        velocity_dims=(1,),
    )
)


# --------------------------------------------------------------------------- Acrobot
_ACRO_M1 = _ACRO_M2 = 1.0
_ACRO_L1 = 1.0
_ACRO_LC1 = _ACRO_LC2 = 0.5
_ACRO_I1 = _ACRO_I2 = 1.0
_ACRO_G = 9.8
_ACRO_DT = 0.2
_ACRO_MAX_VEL_1 = 4 * PI
_ACRO_MAX_VEL_2 = 9 * PI


def _acrobot_dsdt(s: tuple, torque: Any, xp: Any) -> tuple:
    """Acrobot equations of motion ("book" variant), ``s = (th1, th2, dth1, dth2)``."""
    th1, th2, dth1, dth2 = s
    m2, l1, lc1, lc2 = _ACRO_M2, _ACRO_L1, _ACRO_LC1, _ACRO_LC2
    d1 = _ACRO_M1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * xp.cos(th2)) + _ACRO_I1 + _ACRO_I2
    d2 = m2 * (lc2**2 + l1 * lc2 * xp.cos(th2)) + _ACRO_I2
    phi2 = m2 * lc2 * _ACRO_G * xp.cos(th1 + th2 - PI / 2.0)
    phi1 = (
        -m2 * l1 * lc2 * dth2**2 * xp.sin(th2)
        - 2 * m2 * l1 * lc2 * dth2 * dth1 * xp.sin(th2)
        + (_ACRO_M1 * lc1 + m2 * l1) * _ACRO_G * xp.cos(th1 - PI / 2)
        + phi2
    )
    ddth2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dth1**2 * xp.sin(th2) - phi2) / (
        m2 * lc2**2 + _ACRO_I2 - d2**2 / d1
    )
    ddth1 = -(d2 * ddth2 + phi1) / d1
    return dth1, dth2, ddth1, ddth2


def acrobot_step(state: Any, action: Any) -> Any:
    """Acrobot with a continuous torque in [-1, 1] on joint 2; one RK4 step of 0.2 s.

    State ``[theta_0, theta_1, theta_0_dot, theta_1_dot]``, ``theta_0`` measured from
    hanging down; angles wrapped to ``[-pi, pi)``, velocities clipped to 4 pi and 9 pi.
    """
    xp = _xp(state)
    s = _cols(state, 4)
    torque = xp.clip(_cols(action, 1)[0], -1.0, 1.0)
    h = _ACRO_DT
    k1 = _acrobot_dsdt(s, torque, xp)
    k2 = _acrobot_dsdt(tuple(x + h / 2.0 * k for x, k in zip(s, k1)), torque, xp)
    k3 = _acrobot_dsdt(tuple(x + h / 2.0 * k for x, k in zip(s, k2)), torque, xp)
    k4 = _acrobot_dsdt(tuple(x + h * k for x, k in zip(s, k3)), torque, xp)
    ns = [x + h / 6.0 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4)]
    return xp.stack(
        [
            wrap_angle(ns[0]),
            wrap_angle(ns[1]),
            xp.clip(ns[2], -_ACRO_MAX_VEL_1, _ACRO_MAX_VEL_1),
            xp.clip(ns[3], -_ACRO_MAX_VEL_2, _ACRO_MAX_VEL_2),
        ],
        -1,
    )


def _acrobot_goal(states: np.ndarray) -> np.ndarray:
    return -np.cos(states[..., 0]) - np.cos(states[..., 0] + states[..., 1]) > 1.9


def _acrobot_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([PI, 0.0])


register_task(
    TaskSpec(
        id="r3l/AcrobotSparse-v0",
        horizon=500,
        state_names=("theta_0", "theta_1", "theta_0_dot", "theta_1_dot"),
        state_low=np.array([-PI, -PI, -_ACRO_MAX_VEL_1, -_ACRO_MAX_VEL_2]),
        state_high=np.array([PI, PI, _ACRO_MAX_VEL_1, _ACRO_MAX_VEL_2]),
        goal_dims=(0, 1),
        goal_values=_acrobot_goal_values,
        is_goal=_acrobot_goal,
        terminate_at_goal=True,
        reward=sparse_reward,
        goal_text="tip height -cos(th0) - cos(th0 + th1) > 1.9 (terminates)",
        reward_text="-1 per step",
        discount=0.999,
        velocity_dims=(2, 3),
    )
)


# --------------------------------------------------------------------------- Cartpole
_CP_G = 9.8
_CP_MC = 1.0
_CP_MP = 0.1
_CP_TOTAL = _CP_MC + _CP_MP
_CP_HALF_LEN = 0.5
_CP_PML = _CP_MP * _CP_HALF_LEN
_CP_FORCE = 10.0
_CP_DT = 0.01
CARTPOLE_RAIL = 3.0


def cartpole_swingup_step(state: Any, action: Any) -> Any:
    """Cart-pole with force ``10 * action``, Euler with dt 0.01, and a real rail.

    State ``[x, theta, x_dot, theta_dot]``, ``theta`` 0 upright. When the cart would
    pass ``|x| = 3`` it stops there: position clipped and the velocity into the rail
    zeroed.
    """
    xp = _xp(state)
    x, th, xdot, thdot = _cols(state, 4)
    force = _CP_FORCE * xp.clip(_cols(action, 1)[0], -1.0, 1.0)
    cos, sin = xp.cos(th), xp.sin(th)
    temp = (force + _CP_PML * thdot**2 * sin) / _CP_TOTAL
    thacc = (_CP_G * sin - cos * temp) / (_CP_HALF_LEN * (4.0 / 3.0 - _CP_MP * cos**2 / _CP_TOTAL))
    xacc = temp - _CP_PML * thacc * cos / _CP_TOTAL
    x = x + _CP_DT * xdot
    xdot = xdot + _CP_DT * xacc
    th = wrap_angle(th + _CP_DT * thdot)
    thdot = thdot + _CP_DT * thacc
    x = xp.clip(x, -CARTPOLE_RAIL, CARTPOLE_RAIL)
    # At a rail end only the motion into the rail is arrested; the cart can leave it.
    into_rail = ((x >= CARTPOLE_RAIL) & (xdot > 0)) | ((x <= -CARTPOLE_RAIL) & (xdot < 0))
    xdot = xp.where(into_rail, xdot * 0.0, xdot)
    return xp.stack([x, th, xdot, thdot], -1)


def _cartpole_goal(states: np.ndarray) -> np.ndarray:
    return np.cos(states[..., 1]) > 0.9


def _cartpole_reward(states: np.ndarray, in_goal: np.ndarray) -> np.ndarray:
    return np.where(in_goal, np.cos(states[..., 1]), -1.0)


def _cartpole_goal_values(state: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return np.array([0.0, 0.0])


register_task(
    TaskSpec(
        id="r3l/CartpoleSwingupSparse-v0",
        horizon=500,
        state_names=("x", "theta", "x_dot", "theta_dot"),
        # Velocity bounds: the reachable range measured over random and bang-bang
        # rollouts (benchmarks/measure_bounds.py), rounded up.
        state_low=np.array([-CARTPOLE_RAIL, -PI, -10.0, -20.0]),
        state_high=np.array([CARTPOLE_RAIL, PI, 10.0, 20.0]),
        goal_dims=(0, 1),
        goal_values=_cartpole_goal_values,
        is_goal=_cartpole_goal,
        terminate_at_goal=False,
        reward=_cartpole_reward,
        goal_text="cos(theta) > 0.9 (no termination)",
        reward_text="cos(theta) in the goal set, else -1",
        discount=0.999,
        velocity_dims=(2, 3),
    )
)


# --------------------------------------------------------------------------- the envs
class _ClassicControlEnv(SparseTaskEnv):
    """A classic-control task: a pure dynamics function and a start-state sampler."""

    action_bound: float = 1.0
    obs_bound: np.ndarray

    def __init__(self) -> None:
        super().__init__()
        d = self.task.state_dim
        self.action_space = gym.spaces.Box(-self.action_bound, self.action_bound, shape=(1,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(
            -self.obs_bound.astype(np.float32),
            self.obs_bound.astype(np.float32),
            shape=(d,),
            dtype=np.float32,
        )
        self._state = np.zeros(d, dtype=np.float64)

    @staticmethod
    def dynamics(state: Any, action: Any) -> Any:
        raise NotImplementedError

    @staticmethod
    def start_state(rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def _physics_reset(self, rng: np.random.Generator) -> None:
        self._state = np.asarray(self.start_state(rng), dtype=np.float64)

    def _physics_step(self, action: np.ndarray) -> None:
        # One state as Python floats (see _Scalar): the same bits, several times faster.
        action_value = float(action.reshape(-1)[0])
        self._state = np.array(self.dynamics(tuple(self._state.tolist()), (action_value,)))

    def _observe(self) -> np.ndarray:
        return self._state.astype(np.float32)

    def _physics_state(self) -> np.ndarray:
        return self._state.copy()

    def _set_physics_state(self, payload: np.ndarray, observe: bool = True) -> None:
        self._state = payload.copy()

    def _physics_state_size(self) -> int:
        return self.task.state_dim

    @property
    def state(self) -> np.ndarray:
        """The ``float64`` physics state (a copy)."""
        return self._state.copy()


class MountainCarSparseEnv(_ClassicControlEnv):
    """Sparse MountainCar; starts at position U(-0.6, -0.4), velocity 0 (as gymnasium)."""

    task_id = "r3l/MountainCarSparse-v0"
    obs_bound = np.array([1.2, 0.07])  # position is within [-1.2, 0.6]
    dynamics = staticmethod(mountain_car_step)

    def __init__(self) -> None:
        super().__init__()
        self.observation_space = gym.spaces.Box(
            np.array([-1.2, -0.07], dtype=np.float32),
            np.array([0.6, 0.07], dtype=np.float32),
            dtype=np.float32,
        )

    @staticmethod
    def start_state(rng: np.random.Generator) -> np.ndarray:
        return np.array([rng.uniform(-0.6, -0.4), 0.0])


class PendulumSparseEnv(_ClassicControlEnv):
    """Sparse Pendulum, starting hanging down.

    Start: angle U(pi - 1, pi + 1) (wrapped; the authors' start: gymnasium's own start
    anywhere in (-pi, pi] makes the sparse goal trivial), angular velocity U(-1, 1) as
    in gymnasium. Torque in [-2, 2].
    """

    task_id = "r3l/PendulumSparse-v0"
    action_bound = 2.0
    obs_bound = np.array([PI, 8.0])
    dynamics = staticmethod(pendulum_step)

    @staticmethod
    def start_state(rng: np.random.Generator) -> np.ndarray:
        return np.array([wrap_angle(rng.uniform(PI - 1.0, PI + 1.0)), rng.uniform(-1.0, 1.0)])


class AcrobotSparseEnv(_ClassicControlEnv):
    """Sparse Acrobot with a continuous torque on joint 2; all four entries start U(-0.1, 0.1)."""

    task_id = "r3l/AcrobotSparse-v0"
    obs_bound = np.array([PI, PI, _ACRO_MAX_VEL_1, _ACRO_MAX_VEL_2])
    dynamics = staticmethod(acrobot_step)

    @staticmethod
    def start_state(rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(-0.1, 0.1, size=4)


class CartpoleSwingupSparseEnv(_ClassicControlEnv):
    """Sparse Cartpole Swingup, pole starting down.

    Start (the authors'): x U(-1, 1), x_dot U(-2, 2), theta U(pi - 1, pi + 1) (wrapped),
    theta_dot U(-3, 3).
    """

    task_id = "r3l/CartpoleSwingupSparse-v0"
    obs_bound = np.array([CARTPOLE_RAIL, PI, np.inf, np.inf])
    dynamics = staticmethod(cartpole_swingup_step)

    @staticmethod
    def start_state(rng: np.random.Generator) -> np.ndarray:
        return np.array(
            [
                rng.uniform(-1.0, 1.0),
                wrap_angle(rng.uniform(PI - 1.0, PI + 1.0)),
                rng.uniform(-2.0, 2.0),
                rng.uniform(-3.0, 3.0),
            ]
        )
