"""Exact nearest-neighbour indices over a growing set of points.

:class:`KDTreeIndex` keeps a static ``scipy.spatial.cKDTree`` over the older points and
scans the newest ones (a buffer) by brute force; it rebuilds the k-d tree when the
buffer outgrows ``buffer_factor * sqrt(n)``. That balances the amortised rebuild cost
(``O(n log n)`` every ``sqrt(n)`` insertions) against the scan, so a query on a
100k-node tree costs little more than one on a 1k-node tree
(``benchmarks/explore_speed.py`` measures it). Queries are exact; among equidistant
points the lower-cost structure's answer wins deterministically, so a run with the
same insertions gives the same answers.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["BruteForceIndex", "KDTreeIndex", "NearestNeighbors"]


class NearestNeighbors:
    """What the planner needs of a nearest-neighbour index.

    ``add(point, item)`` stores a point with an integer ``item`` (a node id);
    ``nearest(query)`` returns the item of the point closest to ``query``
    (Euclidean distance).
    """

    def __init__(self, dim: int, capacity: int = 1024) -> None:
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.dim = dim
        self._points = np.empty((max(capacity, 16), dim))
        self._sqnorm = np.empty(max(capacity, 16))
        self._items = np.empty(max(capacity, 16), dtype=np.int64)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def _reserve(self, n: int) -> None:
        """Room for ``n`` more points (storage doubles)."""
        while self._n + n > self._points.shape[0]:
            self._points = np.concatenate([self._points, np.empty_like(self._points)])
            self._sqnorm = np.concatenate([self._sqnorm, np.empty_like(self._sqnorm)])
            self._items = np.concatenate([self._items, np.empty_like(self._items)])

    def add(self, point: np.ndarray, item: int) -> None:
        self._reserve(1)
        self._points[self._n] = point
        self._sqnorm[self._n] = point @ point
        self._items[self._n] = item
        self._n += 1

    def add_batch(self, points: np.ndarray, items: np.ndarray) -> None:
        """``add`` for ``[B, dim]`` points."""
        n = len(points)
        self._reserve(n)
        rows = slice(self._n, self._n + n)
        self._points[rows] = points
        self._sqnorm[rows] = np.einsum("bi,bi->b", points, points)
        self._items[rows] = items
        self._n += n

    def nearest(self, query: np.ndarray) -> int:
        raise NotImplementedError

    def nearest_batch(self, queries: np.ndarray) -> np.ndarray:
        """``nearest`` for ``[B, dim]`` queries (a loop by default)."""
        return np.array([self.nearest(q) for q in queries], dtype=np.int64)

    @property
    def points(self) -> np.ndarray:
        return self._points[: self._n]

    def state_dict(self) -> dict[str, Any]:
        return {"points": self.points.copy(), "items": self._items[: self._n].copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._n = 0
        for p, i in zip(state["points"], state["items"]):
            self.add(p, int(i))


def _scan(points: np.ndarray, sqnorm: np.ndarray, query: np.ndarray) -> tuple[int, float]:
    """Index and squared distance of the point nearest ``query``.

    ``|p - q|^2 = |p|^2 - 2 p.q + |q|^2`` with ``|p|^2`` stored: one matrix-vector
    product (3-4x faster than forming the differences).
    """
    d2 = sqnorm - 2.0 * (points @ query)
    j = int(d2.argmin())
    return j, float(d2[j] + query @ query)


def _scan_batch(points: np.ndarray, sqnorm: np.ndarray, queries: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_scan` for ``[B, dim]`` queries: one matrix product."""
    d2 = sqnorm[None, :] - 2.0 * (queries @ points.T)
    j = d2.argmin(axis=1)
    return j, d2[np.arange(len(queries)), j] + np.einsum("bi,bi->b", queries, queries)


class BruteForceIndex(NearestNeighbors):
    """A vectorised linear scan (what the authors did; fine for small trees)."""

    def nearest(self, query: np.ndarray) -> int:
        if not self._n:
            raise LookupError("nearest() on an empty index")
        return int(self._items[_scan(self.points, self._sqnorm[: self._n], query)[0]])


class KDTreeIndex(NearestNeighbors):
    """A k-d tree over older points plus a brute-force buffer of the newest.

    Args:
        dim: point dimension.
        capacity: initial storage (grows by doubling).
        min_buffer: the buffer may always hold this many points.
        buffer_factor: the buffer may hold ``buffer_factor * sqrt(n)`` points.
        max_kd_dim: above this dimension no k-d tree is built, every query scans. k-d
            trees lose to a scan in high dimensions (measured on 50k uniform points, one
            thread: 13-d 32 us against 893 us; 20-d 2238 us against 556 us; 78-d,
            HandReach's state, 14.4 ms against 2.5 ms).
    """

    def __init__(self, dim: int, capacity: int = 1024, *, min_buffer: int = 2048,
                 buffer_factor: float = 16.0, max_kd_dim: int = 16) -> None:
        super().__init__(dim, capacity)
        self.min_buffer, self.buffer_factor = int(min_buffer), float(buffer_factor)
        self.use_kd = dim <= max_kd_dim
        self._kd: cKDTree | None = None
        self._kd_n = 0

    def _maybe_rebuild(self) -> None:
        if not self.use_kd:
            return
        limit = max(self.min_buffer, int(self.buffer_factor * math.sqrt(self._n)))
        if self._n - self._kd_n > limit:
            self._kd = cKDTree(self._points[: self._n].copy())
            self._kd_n = self._n

    def nearest(self, query: np.ndarray) -> int:
        if not self._n:
            raise LookupError("nearest() on an empty index")
        self._maybe_rebuild()
        best, best_d2 = -1, math.inf
        if self._kd is not None:
            d, j = self._kd.query(query)
            best, best_d2 = int(j), float(d) ** 2
        if self._n > self._kd_n:
            lo, hi = self._kd_n, self._n
            j, d2 = _scan(self._points[lo:hi], self._sqnorm[lo:hi], query)
            if d2 < best_d2:
                best = self._kd_n + j
        return int(self._items[best])

    def nearest_batch(self, queries: np.ndarray) -> np.ndarray:
        if not self._n:
            raise LookupError("nearest_batch() on an empty index")
        self._maybe_rebuild()
        best = np.full(len(queries), -1, dtype=np.int64)
        best_d2 = np.full(len(queries), math.inf)
        if self._kd is not None:
            d, j = self._kd.query(queries)
            best, best_d2 = j.astype(np.int64), d**2
        if self._n > self._kd_n:
            lo, hi = self._kd_n, self._n
            j, d2 = _scan_batch(self._points[lo:hi], self._sqnorm[lo:hi], queries)
            closer = d2 < best_d2
            best[closer] = lo + j[closer]
        return self._items[best]

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._kd, self._kd_n = None, 0
        kd_n = int(state.get("kd_n", 0)) if self.use_kd else 0
        if kd_n:
            self._kd = cKDTree(self._points[:kd_n].copy())
            self._kd_n = kd_n

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "kd_n": self._kd_n}
