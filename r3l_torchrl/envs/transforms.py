"""Snapshot-capable TorchRL envs: :class:`SnapshotGymWrapper` and :class:`SnapshotTransform`.

TorchRL restores an env state through ``env.reset(td, set_state=True)``, with the state
under keys declared in the env's ``state_spec``. It forwards ``set_state`` to the base
env's ``_reset`` (a transform never sees the flag), so the work is split in two:

* :class:`SnapshotGymWrapper` is a ``GymWrapper`` around any gymnasium env implementing
  :class:`~r3l_torchrl.envs.snapshot.SnapshotEnv`; it declares ``set_state`` support and,
  when asked, restores the snapshot found in the reset tensordict instead of drawing a
  new start state.
* :class:`SnapshotTransform` declares the ``"snapshot"`` entry in the observation and
  state specs (``float64``, ``[snapshot_size]``) and writes the current snapshot into
  every tensordict the env produces, on ``reset`` and on ``step``.

:func:`r3l_torchrl.envs.make_env` builds both for a task id.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import GymWrapper, Transform

from r3l_torchrl.envs.base import SparseTaskEnv
from r3l_torchrl.envs.snapshot import SnapshotEnv, check_snapshot, check_snapshot_env

__all__ = ["SnapshotGymWrapper", "SnapshotTransform"]

DEFAULT_SNAPSHOT_KEY = "snapshot"


class SnapshotGymWrapper(GymWrapper):
    """A ``GymWrapper`` whose ``reset(td, set_state=True)`` restores ``td["snapshot"]``.

    Args:
        env: a gymnasium env whose ``unwrapped`` implements
            :class:`~r3l_torchrl.envs.snapshot.SnapshotEnv`.

    Keyword Args:
        snapshot_key: where the reset tensordict carries the snapshot.
        **kwargs: passed to ``GymWrapper``.

    Raises:
        TypeError: the env does not implement the protocol (names what is missing).

    Use it under :class:`SnapshotTransform`, which puts the snapshot into the specs
    and into every tensordict; :func:`r3l_torchrl.envs.make_env` does both.
    """

    _supports_set_state = True

    def __init__(self, env: Any = None, *, snapshot_key: str = DEFAULT_SNAPSHOT_KEY, **kwargs: Any) -> None:
        self.snapshot_env: SnapshotEnv = check_snapshot_env(env)
        self.snapshot_key = snapshot_key
        super().__init__(env, **kwargs)

    def _reset(
        self, tensordict: TensorDictBase | None = None, *, set_state: bool = False, **kwargs: Any
    ) -> TensorDictBase:
        if not set_state:
            return super()._reset(tensordict, **kwargs)
        if tensordict is None or self.snapshot_key not in tensordict.keys():
            raise ValueError(f"reset(td, set_state=True) needs td[{self.snapshot_key!r}], a snapshot this env produced")
        snapshot = tensordict.get(self.snapshot_key)
        if not getattr(self._env, "has_reset", True):
            # gymnasium's OrderEnforcing refuses a step before any reset.
            self._env.reset()
        snapshot = snapshot.detach().cpu().numpy()
        if not isinstance(self.snapshot_env, SparseTaskEnv):  # (the built-in tasks check their own)
            check_snapshot(self.snapshot_env, snapshot, handed=True)
        obs = self.snapshot_env.restore_snapshot(snapshot)
        out = TensorDict(self.read_obs(obs), batch_size=self.batch_size)
        return out.to(self.device) if self.device is not None else out


class SnapshotTransform(Transform):
    """Writes the env's snapshot into every tensordict and declares it in the specs.

    Keyword Args:
        snapshot_key: the key of the snapshot entry (default ``"snapshot"``).

    The parent's base env must be a :class:`SnapshotGymWrapper`; the check runs when
    the transform is attached, before any step.

    Examples:
        >>> import torch
        >>> from r3l_torchrl.envs import make_env
        >>> env = make_env("r3l/MountainCarSparse-v0")
        >>> td = env.reset()
        >>> td["snapshot"].dtype
        torch.float64
        >>> td = env.rand_step(td)
        >>> restored = env.reset(td.select("snapshot").clone(), set_state=True)
        >>> bool((restored["snapshot"] == td["snapshot"]).all())
        True
    """

    def __init__(self, *, snapshot_key: str = DEFAULT_SNAPSHOT_KEY) -> None:
        super().__init__(in_keys=[], out_keys=[snapshot_key])
        self.snapshot_key = snapshot_key

    def set_container(self, container: Any) -> None:
        super().set_container(container)
        base = getattr(self.parent, "base_env", None)
        if base is not None and not isinstance(base, SnapshotGymWrapper):
            raise TypeError(
                f"SnapshotTransform needs a SnapshotGymWrapper base env, got "
                f"{type(base).__name__}; build it with r3l_torchrl.envs.make_env or "
                "wrap the gymnasium env in SnapshotGymWrapper"
            )
        if base is not None and base.snapshot_key != self.snapshot_key:
            raise ValueError(
                f"snapshot keys disagree: transform writes {self.snapshot_key!r}, "
                f"base env restores from {base.snapshot_key!r}"
            )

    @property
    def _snapshot_env(self) -> SnapshotEnv:
        return self.parent.base_env.snapshot_env

    def _current(self, device: torch.device | None) -> torch.Tensor:
        snap = torch.from_numpy(np.asarray(self._snapshot_env.save_snapshot()))
        return snap if device is None else snap.to(device)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.snapshot_key, self._current(next_tensordict.device))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.snapshot_key, self._current(tensordict_reset.device))
        return tensordict_reset

    def _snapshot_spec(self, device: torch.device | None) -> Unbounded:
        size = int(self._snapshot_env.snapshot_size)
        return Unbounded(shape=(size,), dtype=torch.float64, device=device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.snapshot_key] = self._snapshot_spec(observation_spec.device)
        return observation_spec

    def transform_state_spec(self, state_spec: Composite) -> Composite:
        state_spec[self.snapshot_key] = self._snapshot_spec(state_spec.device)
        return state_spec

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Outside an env (e.g. in a replay buffer) there is nothing to snapshot.
        return tensordict
