"""``GoalSubspaceIndex``: the planner's choice of node for goal-biased samples, as a part.

With ``goal_subspace`` a goal-biased sample's other dimensions are random, so the node
nearest it in the goal dimensions alone is extended, not the node nearest in all of
them. This part keeps that second index beside the planner's own:

* ``lookahead=L`` indexes each node at ``s + L (s - s_parent)`` in the goal dimensions,
  where it heads if it keeps its last motion, rather than where it stands;
* ``tries=K`` lets a node answer at most ``K`` goal-biased samples, then takes it out of
  the index (the index must support ``remove``).

The planner hands it every expandable node (:meth:`add`, :meth:`add_batch`) and asks it
for the node a goal-biased sample extends (:meth:`nearest`); ``docs/planner.md`` says
where each option helps and how it was measured.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from r3l_torchrl.planning.nearest import KDTreeIndex, NearestNeighbors

__all__ = ["GoalSubspaceIndex"]


class GoalSubspaceIndex:
    """Nearest nodes in the goal dimensions, for goal-biased samples.

    Args:
        goal_dims: the state dimensions a goal-biased sample sets.

    Keyword Args:
        lookahead: index nodes at ``s + lookahead * (s - s_parent)`` (0: at ``s``).
        tries: goal-biased samples a node answers before it leaves the index (0: no limit).
        nn_factory: ``dim -> NearestNeighbors`` (default :class:`KDTreeIndex`).
    """

    def __init__(
        self,
        goal_dims: Any,
        *,
        lookahead: float = 0.0,
        tries: int = 0,
        nn_factory: Callable[[int], NearestNeighbors] = KDTreeIndex,
    ) -> None:
        self.dims = np.asarray(goal_dims, dtype=np.int64)
        if not self.dims.size:
            raise ValueError("GoalSubspaceIndex needs a task with goal dimensions")
        self.lookahead, self.tries = float(lookahead), int(tries)
        self.nn_factory = nn_factory
        self.index: NearestNeighbors = nn_factory(int(self.dims.size))
        self.picks = np.zeros(0, dtype=np.int64)

    def keys(self, s: np.ndarray, s_parent: np.ndarray) -> np.ndarray:
        """Where nodes at normalised ``s`` (children of ``s_parent``) sit in the index."""
        g = self.dims
        if not self.lookahead:
            return s[..., g]
        return s[..., g] + self.lookahead * (s[..., g] - s_parent[..., g])

    def rebuild(
        self, norm: np.ndarray, parent: np.ndarray, expandable: np.ndarray, picks: np.ndarray | None = None
    ) -> None:
        """A new index over a tree's nodes: normalised states ``norm [n, d]``, parents
        (``-1`` for the root), which nodes can be extended, and each node's answered
        goal samples so far (``picks``; zeros for a new tree)."""
        n = len(norm)
        self.picks = np.zeros(max(n, 1), dtype=np.int64)
        if picks is not None:
            self.picks[: len(picks)] = picks
        self.index = self.nn_factory(int(self.dims.size))
        parent = np.where(parent < 0, np.arange(n), parent)  # the root: no motion yet
        keys = self.keys(norm, norm[parent])
        retired = self.picks[:n] >= self.tries if self.tries else np.zeros(n, bool)
        for node in range(n):
            if expandable[node] and not retired[node]:
                self.index.add(keys[node], node)

    def add(self, s: np.ndarray, s_parent: np.ndarray, node: int) -> None:
        self._grow(node + 1)
        self.index.add(self.keys(s, s_parent), node)

    def add_batch(self, s: np.ndarray, s_parent: np.ndarray, nodes: np.ndarray) -> None:
        if len(nodes):
            self._grow(int(np.max(nodes)) + 1)
        self.index.add_batch(self.keys(s, s_parent), nodes)

    def nearest(self, query: np.ndarray) -> int:
        """The node a goal-biased sample (its goal coordinates, ``query``) extends; with
        ``tries``, that node has answered one more sample."""
        near = self.index.nearest(query)
        if self.tries:
            self.picks[near] += 1
            if self.picks[near] == self.tries:
                self.index.remove(near)
        return near

    def _grow(self, n: int) -> None:
        while self.picks.shape[0] < n:
            self.picks = np.concatenate([self.picks, np.zeros_like(self.picks)])

    def state_dict(self, n: int) -> dict[str, Any]:
        """The answered samples of the first ``n`` nodes (the index is rebuilt from the tree)."""
        self._grow(n)
        return {"picks": self.picks[:n].copy()}
