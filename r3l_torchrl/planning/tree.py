"""The search tree: preallocated, growable arrays of nodes."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

__all__ = ["SearchTree"]

_FIELDS = (
    "observation",
    "snapshot",
    "action",
    "reward",
    "parent",
    "ret",
    "depth",
    "is_goal",
    "terminated",
    "truncated",
)


class SearchTree:
    """Nodes of an R3L tree, in arrays that double when full.

    A node holds its state (the env's own observation), its snapshot, the action and
    reward of the transition from its parent, the parent index (-1 for the root), the
    return from the root, its depth (steps from the root), whether it is in the goal
    set, and whether the env ended the episode there (terminated, or truncated at the
    horizon).

    Args:
        obs_dim: observation size.
        snapshot_size: snapshot size.
        action_dim: action size.
        capacity: initial number of node slots.
        observation_dtype: the env's observation dtype (default ``float32``, the built-in
            tasks'): a ``float64`` env's states are kept exactly.
    """

    def __init__(
        self,
        obs_dim: int,
        snapshot_size: int,
        action_dim: int,
        capacity: int = 4096,
        observation_dtype: Any = np.float32,
    ) -> None:
        cap = max(int(capacity), 16)
        self.observation = np.zeros((cap, obs_dim), dtype=observation_dtype)
        self.snapshot = np.zeros((cap, snapshot_size), dtype=np.float64)
        self.action = np.zeros((cap, action_dim), dtype=np.float32)
        self.reward = np.zeros(cap, dtype=np.float64)
        self.parent = np.full(cap, -1, dtype=np.int64)
        self.ret = np.zeros(cap, dtype=np.float64)
        self.depth = np.zeros(cap, dtype=np.int64)
        self.is_goal = np.zeros(cap, dtype=bool)
        self.terminated = np.zeros(cap, dtype=bool)
        self.truncated = np.zeros(cap, dtype=bool)
        self.n = 0

    def __len__(self) -> int:
        return self.n

    def _grow(self) -> None:
        for name in _FIELDS:
            arr = getattr(self, name)
            new = np.zeros((2 * arr.shape[0], *arr.shape[1:]), dtype=arr.dtype)
            new[: arr.shape[0]] = arr
            setattr(self, name, new)

    def add_root(self, observation: np.ndarray, snapshot: np.ndarray, is_goal: bool = False) -> int:
        if self.n:
            raise RuntimeError("the tree already has a root")
        self.observation[0] = observation
        self.snapshot[0] = snapshot
        self.is_goal[0] = is_goal
        self.n = 1
        return 0

    def add(
        self,
        parent: int,
        observation: np.ndarray,
        snapshot: np.ndarray,
        action: np.ndarray,
        reward: float,
        is_goal: bool,
        terminated: bool,
        truncated: bool,
    ) -> int:
        if self.n == self.observation.shape[0]:
            self._grow()
        i = self.n
        self.observation[i] = observation
        self.snapshot[i] = snapshot
        self.action[i] = action
        self.reward[i] = reward
        self.parent[i] = parent
        self.ret[i] = self.ret[parent] + reward
        self.depth[i] = self.depth[parent] + 1
        self.is_goal[i] = is_goal
        self.terminated[i] = terminated
        self.truncated[i] = truncated
        self.n = i + 1
        return i

    def add_batch(
        self,
        parent: np.ndarray,
        observation: np.ndarray,
        snapshot: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        is_goal: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> np.ndarray:
        """``add`` for ``B`` nodes (their parents already in the tree); returns their ids."""
        n = len(parent)
        while self.n + n > self.observation.shape[0]:
            self._grow()
        ids = np.arange(self.n, self.n + n)
        self.observation[ids], self.snapshot[ids], self.action[ids] = observation, snapshot, action
        self.reward[ids], self.parent[ids] = reward, parent
        self.ret[ids] = self.ret[parent] + reward
        self.depth[ids] = self.depth[parent] + 1
        self.is_goal[ids], self.terminated[ids], self.truncated[ids] = is_goal, terminated, truncated
        self.n += n
        return ids

    def path(self, leaf: int) -> np.ndarray:
        """Node indices from the root to ``leaf``."""
        out = np.empty(int(self.depth[leaf]) + 1, dtype=np.int64)
        node = leaf
        for k in range(out.shape[0] - 1, -1, -1):
            out[k] = node
            node = int(self.parent[node])
        return out

    def goal_nodes(self) -> np.ndarray:
        return np.flatnonzero(self.is_goal[: self.n])

    def as_tensordict(self) -> TensorDict:
        """The whole tree as a TensorDict ``[n]`` (shares memory with the arrays)."""
        return TensorDict(
            {name: torch.from_numpy(getattr(self, name)[: self.n]) for name in _FIELDS},
            batch_size=[self.n],
        )

    @classmethod
    def from_tensordict(cls, td: TensorDict) -> SearchTree:
        """A tree from :meth:`as_tensordict`'s layout (e.g. a saved ``r3l explore`` tree)."""
        tree = cls(
            td["observation"].shape[-1],
            td["snapshot"].shape[-1],
            td["action"].shape[-1],
            len(td),
            observation_dtype=td["observation"].numpy().dtype,
        )
        tree.load_state_dict({name: td[name].numpy() for name in _FIELDS})
        return tree

    def state_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name)[: self.n].copy() for name in _FIELDS}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = len(state["parent"])
        while self.observation.shape[0] < n:
            self._grow()
        for name in _FIELDS:
            getattr(self, name)[:n] = state[name]
        self.n = n
