"""Batched classic-control tasks as one TorchRL env: ``B`` copies stepped by one tensor op.

The dynamics are the very functions the gymnasium tasks step (written once for NumPy
and PyTorch), the start states come from the same samplers, and the goal test and
reward from the same :class:`~r3l_torchrl.envs.tasks.TaskSpec`; the results agree with
the single env to floating-point rounding (NumPy's and PyTorch's ``cos`` may differ in
the last bit). Physics in ``float64``, observations ``float32``, as in the single env.

Keys: ``observation``, ``action``, ``("next", "reward" | "done" | "terminated" |
"truncated")``, and ``"is_goal"`` and ``"step_count"`` (steps since the episode began)
beside the observation. Partial resets (``"_reset"``) reset only the rows asked for.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from r3l_torchrl.envs.classic import (
    AcrobotSparseEnv,
    CartpoleSwingupSparseEnv,
    MountainCarSparseEnv,
    PendulumSparseEnv,
)
from r3l_torchrl.envs.tasks import get_task

__all__ = ["BatchedClassicEnv", "BATCHED_TASKS"]

_CLASSES = {c.task_id: c for c in (MountainCarSparseEnv, PendulumSparseEnv, AcrobotSparseEnv,
                                    CartpoleSwingupSparseEnv)}
#: Task ids with a batched implementation.
BATCHED_TASKS: tuple[str, ...] = tuple(_CLASSES)


class BatchedClassicEnv(EnvBase):
    """``num_envs`` copies of a classic-control sparse task, stepped together.

    Args:
        task_id: one of :data:`BATCHED_TASKS`.
        num_envs: the batch size.

    Keyword Args:
        device: where the tensors live (the dynamics run there too).
        seed: seeds the start-state generator.

    Examples:
        >>> env = BatchedClassicEnv("r3l/MountainCarSparse-v0", num_envs=8, seed=0)
        >>> env.rollout(200)["next", "observation"].shape
        torch.Size([8, 200, 2])
    """

    def __init__(self, task_id: str, num_envs: int, *, device: torch.device | str | None = None,
                 seed: int = 0) -> None:
        if task_id not in _CLASSES:
            raise ValueError(
                f"no batched implementation of {task_id!r}; batched tasks: {', '.join(BATCHED_TASKS)}"
            )
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        super().__init__(batch_size=torch.Size([num_envs]), device=device or "cpu")
        self.task = get_task(task_id)
        self._cls = _CLASSES[task_id]
        single = self._cls()
        d = self.task.state_dim
        dev = self.device
        self._a_low = torch.as_tensor(single.action_space.low, dtype=torch.float64, device=dev)
        self._a_high = torch.as_tensor(single.action_space.high, dtype=torch.float64, device=dev)
        self.observation_spec = Composite(
            observation=Bounded(
                torch.as_tensor(single.observation_space.low, device=dev).expand(num_envs, d),
                torch.as_tensor(single.observation_space.high, device=dev).expand(num_envs, d),
                shape=(num_envs, d), dtype=torch.float32, device=dev),
            is_goal=Unbounded(shape=(num_envs, 1), dtype=torch.bool, device=dev),
            step_count=Unbounded(shape=(num_envs, 1), dtype=torch.int64, device=dev),
            shape=(num_envs,), device=dev,
        )
        self.action_spec = Bounded(
            self._a_low.float().expand(num_envs, 1), self._a_high.float().expand(num_envs, 1),
            shape=(num_envs, 1), dtype=torch.float32, device=dev)
        self.reward_spec = Unbounded(shape=(num_envs, 1), dtype=torch.float32, device=dev)
        flag = Categorical(2, shape=(num_envs, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(),
                                   shape=(num_envs,), device=dev)
        self._rng = np.random.default_rng(seed)
        self._state = torch.zeros(num_envs, d, dtype=torch.float64, device=dev)
        self._steps = torch.zeros(num_envs, 1, dtype=torch.int64, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def sim_state_dict(self) -> dict[str, Any]:
        """The simulation (states, step counters, start-state generator), for checkpoints.

        (Not ``state_dict``: that is ``torch.nn.Module``'s, for parameters and buffers.)
        """
        return {"state": self._state.clone(), "steps": self._steps.clone(),
                "rng": self._rng.bit_generator.state}

    def load_sim_state_dict(self, saved: dict[str, Any]) -> None:
        self._state = saved["state"].to(self.device, torch.float64).clone()
        self._steps = saved["steps"].to(self.device).clone()
        self._rng.bit_generator.state = saved["rng"]

    def _start_states(self, n: int) -> torch.Tensor:
        rows = np.stack([self._cls.start_state(self._rng) for _ in range(n)])
        return torch.as_tensor(rows, dtype=torch.float64, device=self.device)

    def _observe(self, in_goal: torch.Tensor | None = None) -> TensorDict:
        obs = self._state.float()
        if in_goal is None:
            in_goal = self._goal(obs)
        return TensorDict({"observation": obs, "is_goal": in_goal.unsqueeze(-1),
                           "step_count": self._steps.clone()}, batch_size=self.batch_size,
                          device=self.device)

    def _goal(self, obs: torch.Tensor) -> torch.Tensor:
        states = obs.double().cpu().numpy()
        return torch.as_tensor(self.task.is_goal(states), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            self._state = self._start_states(self.batch_size[0])
            self._steps.zero_()
        else:
            rows = mask.reshape(-1).nonzero().squeeze(-1)
            if rows.numel():
                self._state[rows] = self._start_states(rows.numel())
                self._steps[rows] = 0
        return self._observe()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").to(torch.float64)
        action = torch.maximum(torch.minimum(action, self._a_high), self._a_low)
        self._state = self._cls.dynamics(self._state, action)
        self._steps += 1
        states = self._state.float().double().cpu().numpy()
        flags = self.task.outcome(states, self._steps.squeeze(-1).cpu().numpy())
        in_goal, reward, terminated, truncated = (torch.as_tensor(f, device=self.device) for f in flags)
        reward = reward.float().unsqueeze(-1)
        terminated, truncated = terminated.unsqueeze(-1), truncated.unsqueeze(-1)
        out = self._observe(in_goal)
        out.update({"reward": reward, "terminated": terminated, "truncated": truncated,
                    "done": terminated | truncated})
        return out
