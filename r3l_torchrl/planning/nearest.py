"""Exact nearest-neighbour indices over a growing set of points.

:class:`KDTreeIndex` (one query at a time: the serial planner) keeps a static
``scipy.spatial.cKDTree`` over the older points and scans the newest ones (a buffer)
by brute force; it rebuilds the k-d tree when the buffer outgrows
``buffer_factor * sqrt(n)``. That balances the amortised rebuild cost (``O(n log n)``
every ``sqrt(n)`` insertions) against the scan, so a query on a 100k-node tree costs
little more than one on a 1k-node tree
(``benchmarks/explore_speed.py`` measures it). Queries are exact; among equidistant
points the lower-cost structure's answer wins deterministically, so a run with the
same insertions gives the same answers. ``remove(item)`` takes a point out (the
planner's ``goal_tries``): a removed point's stored square norm becomes infinite, so
scans pass over it, and a k-d tree holding removed points asks for as many more
neighbours as it holds removed ones until it is rebuilt over the live points only.

:class:`KDForestIndex` (``B`` queries at a time: the batched planner) keeps several
k-d trees instead, merged as a binary counter (the Bentley-Saxe logarithmic method),
and a small buffer: a batch of queries costs about the same per tree whatever its
size, but a buffered point costs every query, so the big sqrt(n) buffer that suits
single queries is what a batch pays most for (measured: ``docs/performance.md``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["BruteForceIndex", "KDForestIndex", "KDTreeIndex", "NearestNeighbors"]


class NearestNeighbors:
    """What the planner needs of a nearest-neighbour index.

    ``add(point, item)`` stores a point with an integer ``item`` (a node id);
    ``nearest(query)`` returns the item of the point closest to ``query``
    (Euclidean distance); ``remove(item)`` takes the item's point out.
    """

    def __init__(self, dim: int, capacity: int = 1024) -> None:
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.dim = dim
        self._points = np.empty((max(capacity, 16), dim))
        self._sqnorm = np.empty(max(capacity, 16))
        self._items = np.empty(max(capacity, 16), dtype=np.int64)
        self._n = 0
        self._removed: list[int] = []  # rows taken out by remove(), in order

    def __len__(self) -> int:
        """The number of points held (removed ones not counted)."""
        return self._n - len(self._removed)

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

    def remove(self, item: int) -> None:
        """Takes ``item``'s point out of the index (``KeyError`` if it holds none)."""
        rows = np.flatnonzero(self._items[: self._n] == item)
        rows = rows[np.isfinite(self._sqnorm[rows])]
        if not rows.size:
            raise KeyError(f"the index holds no point for item {item}")
        for row in rows:
            self._sqnorm[row] = math.inf  # every scan's distance to it is now infinite
            self._removed.append(int(row))
            self._removed_row(int(row))

    def _removed_row(self, row: int) -> None:
        """What a subclass's structures need when ``row`` is removed."""

    def nearest(self, query: np.ndarray) -> int:
        raise NotImplementedError

    def nearest_batch(self, queries: np.ndarray) -> np.ndarray:
        """``nearest`` for ``[B, dim]`` queries (a loop by default)."""
        return np.array([self.nearest(q) for q in queries], dtype=np.int64)

    def _check_not_empty(self, what: str = "nearest()") -> None:
        if not len(self):
            raise LookupError(f"{what} on an empty index")

    @property
    def points(self) -> np.ndarray:
        """Every point added, removed ones included (rows in the order added)."""
        return self._points[: self._n]

    def state_dict(self) -> dict[str, Any]:
        return {
            "points": self.points.copy(),
            "items": self._items[: self._n].copy(),
            "removed": np.array(self._removed, dtype=np.int64),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._n, self._removed = 0, []
        for p, i in zip(state["points"], state["items"]):
            self.add(p, int(i))
        for row in state["removed"]:
            self._sqnorm[int(row)] = math.inf
            self._removed.append(int(row))


def _scan(points: np.ndarray, sqnorm: np.ndarray, query: np.ndarray) -> tuple[int, float]:
    """Index and squared distance of the point nearest ``query``.

    ``|p - q|^2 = |p|^2 - 2 p.q + |q|^2`` with ``|p|^2`` stored: one matrix-vector
    product (faster than forming the differences: ``docs/performance.md``).
    """
    d2 = sqnorm - 2.0 * (points @ query)
    j = int(d2.argmin())
    return j, float(d2[j] + query @ query)


def _scan_batch(points: np.ndarray, sqnorm: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_scan` for ``[B, dim]`` queries: one matrix product."""
    d2 = sqnorm[None, :] - 2.0 * (queries @ points.T)
    j = d2.argmin(axis=1)
    return j, d2[np.arange(len(queries)), j] + np.einsum("bi,bi->b", queries, queries)


def _kdtree(points: np.ndarray) -> cKDTree:
    """A sliding-midpoint k-d tree over a copy of ``points``.

    scipy's default (median splits, compacted) builds slower and answers the planner's
    queries no faster (``docs/performance.md``).
    """
    return cKDTree(points.copy(), balanced_tree=False, compact_nodes=False)


class BruteForceIndex(NearestNeighbors):
    """A vectorised linear scan (what the authors did; fine for small trees)."""

    def nearest(self, query: np.ndarray) -> int:
        self._check_not_empty()
        return int(self._items[_scan(self.points, self._sqnorm[: self._n], query)[0]])


class KDTreeIndex(NearestNeighbors):
    """A k-d tree over older points plus a brute-force buffer of the newest.

    Args:
        dim: point dimension.
        capacity: initial storage (grows by doubling).
        min_buffer: the buffer may always hold this many points.
        buffer_factor: the buffer may hold ``buffer_factor * sqrt(n)`` points.
        max_kd_dim: above this dimension no k-d tree is built, every query scans: k-d
            trees lose to a scan in high dimensions (``docs/performance.md``).
        max_removed: the k-d tree is rebuilt over the live points once it holds more
            removed ones than this (until then a query asks for that many more).
    """

    def __init__(
        self,
        dim: int,
        capacity: int = 1024,
        *,
        min_buffer: int = 2048,
        buffer_factor: float = 16.0,
        max_kd_dim: int = 16,
        max_removed: int = 32,
    ) -> None:
        super().__init__(dim, capacity)
        self.min_buffer, self.buffer_factor = int(min_buffer), float(buffer_factor)
        self.use_kd = dim <= max_kd_dim
        self.max_removed = int(max_removed)
        self._kd: cKDTree | None = None
        self._kd_n = 0  # rows [0, _kd_n) are in the k-d tree (its live ones: _kd_rows)
        self._kd_rows = np.empty(0, dtype=np.int64)
        self._kd_removed = 0  # rows in the k-d tree removed since it was built

    def _build(self, n: int) -> None:
        """The k-d tree over the live rows among the first ``n``."""
        rows = np.flatnonzero(np.isfinite(self._sqnorm[:n]))
        self._kd = _kdtree(self._points[rows]) if rows.size else None
        self._kd_n, self._kd_rows, self._kd_removed = n, rows, 0

    def _removed_row(self, row: int) -> None:
        self._kd_removed += row < self._kd_n

    def _maybe_rebuild(self) -> None:
        if not self.use_kd:
            return
        limit = max(self.min_buffer, int(self.buffer_factor * math.sqrt(self._n)))
        if self._n - self._kd_n > limit or self._kd_removed > self.max_removed:
            self._build(self._n)

    def _kd_query(self, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows and squared distances of the nearest live k-d tree points to ``[B, dim]`` queries."""
        kd = self._kd
        if kd is None:
            raise RuntimeError("no k-d tree built yet")
        if not self._kd_removed:
            d, j = kd.query(queries)
            return self._kd_rows[j], d * d
        k = min(1 + self._kd_removed, len(self._kd_rows))
        d, j = kd.query(queries, k=k)
        d, j = d.reshape(len(queries), k), j.reshape(len(queries), k)
        rows = self._kd_rows[j]
        first = np.isfinite(self._sqnorm[rows]).argmax(axis=1)  # the nearest live one
        pick = np.arange(len(queries))
        live = np.isfinite(self._sqnorm[rows[pick, first]])
        return rows[pick, first], np.where(live, d[pick, first] ** 2, math.inf)

    def nearest(self, query: np.ndarray) -> int:
        self._check_not_empty()
        self._maybe_rebuild()
        best, best_d2 = -1, math.inf
        if self._kd is not None:
            if self._kd_removed:
                rows, d2 = self._kd_query(np.asarray(query, dtype=np.float64)[None])
                best, best_d2 = int(rows[0]), float(d2[0])
            else:
                d, j = self._kd.query(query)
                best, best_d2 = int(self._kd_rows[j]), float(d) ** 2
        if self._n > self._kd_n:
            lo, hi = self._kd_n, self._n
            j, scan_d2 = _scan(self._points[lo:hi], self._sqnorm[lo:hi], query)
            if scan_d2 < best_d2:
                best = self._kd_n + j
        return int(self._items[best])

    def nearest_batch(self, queries: np.ndarray) -> np.ndarray:
        self._check_not_empty("nearest_batch()")
        self._maybe_rebuild()
        best = np.full(len(queries), -1, dtype=np.int64)
        best_d2 = np.full(len(queries), math.inf)
        if self._kd is not None:
            best, best_d2 = self._kd_query(queries)
        if self._n > self._kd_n:
            lo, hi = self._kd_n, self._n
            j, d2 = _scan_batch(self._points[lo:hi], self._sqnorm[lo:hi], queries)
            closer = d2 < best_d2
            best[closer] = lo + j[closer]
        return self._items[best]

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._kd, self._kd_n, self._kd_rows, self._kd_removed = None, 0, np.empty(0, np.int64), 0
        kd_n = int(state.get("kd_n", 0)) if self.use_kd else 0
        if kd_n:
            self._build(kd_n)

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "kd_n": self._kd_n}


class KDForestIndex(NearestNeighbors):
    """k-d trees over blocks of the points, merged as a binary counter, plus a buffer.

    The newest points (fewer than ``leaf_size``) are scanned; a full buffer becomes a
    k-d tree, and two trees of the same size are rebuilt as one (so about
    ``log2(n / leaf_size)`` trees exist, and a point is rebuilt into a bigger tree
    ``log2(n / leaf_size)`` times in its life). A query asks every tree and scans the
    buffer (its costs against :class:`KDTreeIndex`'s: ``docs/performance.md``).

    Args:
        dim: point dimension.
        capacity: initial storage (grows by doubling).
        leaf_size: the buffer's size and the smallest tree's.
        max_kd_dim: above this dimension no k-d tree is built, every query scans
            (see :class:`KDTreeIndex`).
    """

    def __init__(self, dim: int, capacity: int = 1024, *, leaf_size: int = 256, max_kd_dim: int = 16) -> None:
        super().__init__(dim, capacity)
        if leaf_size < 1:
            raise ValueError(f"leaf_size must be >= 1, got {leaf_size}")
        self.leaf_size = int(leaf_size)
        self.use_kd = dim <= max_kd_dim
        self._blocks: list[tuple[int, int]] = []  # [lo, hi) rows of each tree, oldest first
        self._trees: dict[tuple[int, int], cKDTree] = {}

    @property
    def _indexed(self) -> int:
        return self._blocks[-1][1] if self._blocks else 0

    def _update_blocks(self) -> None:
        """Full buffers become blocks; equal-sized last blocks merge (a binary counter)."""
        if not self.use_kd or self._n - self._indexed < self.leaf_size:
            return
        while self._n - self._indexed >= self.leaf_size:
            self._blocks.append((self._indexed, self._indexed + self.leaf_size))
            while len(self._blocks) >= 2 and (
                self._blocks[-1][1] - self._blocks[-1][0] == self._blocks[-2][1] - self._blocks[-2][0]
            ):
                (lo, _), (_, hi) = self._blocks[-2:]
                self._blocks[-2:] = [(lo, hi)]
        # Trees are built when first queried, so a merge cascade builds only its result;
        # the trees of merged blocks are dropped.
        self._trees = {b: self._trees[b] for b in self._blocks if b in self._trees}

    def _tree(self, block: tuple[int, int]) -> cKDTree:
        tree = self._trees.get(block)
        if tree is None:
            lo, hi = block
            tree = self._trees[block] = _kdtree(self._points[lo:hi])
        return tree

    def remove(self, item: int) -> None:
        """Not supported: its k-d trees cannot skip removed points."""
        raise NotImplementedError(
            "KDForestIndex does not remove points; use KDTreeIndex or BruteForceIndex (the serial planner's)"
        )

    def nearest(self, query: np.ndarray) -> int:
        return int(self.nearest_batch(np.asarray(query, dtype=np.float64)[None])[0])

    def nearest_batch(self, queries: np.ndarray) -> np.ndarray:
        self._check_not_empty("nearest_batch()")
        self._update_blocks()
        best = np.zeros(len(queries), dtype=np.int64)
        best_d2 = np.full(len(queries), math.inf)
        for block in self._blocks:
            d, j = self._tree(block).query(queries)
            d2 = d * d
            closer = d2 < best_d2
            best[closer], best_d2[closer] = block[0] + j[closer], d2[closer]
        lo, hi = self._indexed, self._n
        if hi > lo:
            j, d2 = _scan_batch(self._points[lo:hi], self._sqnorm[lo:hi], queries)
            closer = d2 < best_d2
            best[closer] = lo + j[closer]
        return self._items[best]

    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "blocks": np.array(self._blocks, dtype=np.int64).reshape(-1, 2)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self._trees = {}
        blocks = state["blocks"] if self.use_kd else []
        self._blocks = [(int(lo), int(hi)) for lo, hi in blocks]
