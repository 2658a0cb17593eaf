"""An exact nearest-neighbour index for the compiled planner: a k-d tree grown point by point.

The tree's operations are numba functions over preallocated arrays, so that the compiled
planner's kernel (:func:`r3l_torchrl.planning.kernels.grow`) queries and extends it
without leaving compiled code; :class:`IncrementalKDIndex` is the same tree behind the
:class:`~r3l_torchrl.planning.nearest.NearestNeighbors` interface. Its costs are
measured in ``benchmarks/explore_speed.py`` (``nearest``) and ``docs/performance.md``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from r3l_torchrl.planning.nearest import NearestNeighbors

__all__ = ["IncrementalKDIndex", "kd_insert", "kd_nearest", "kd_rebuild"]

# Slots of a k-d tree's ``kstate``: its points, its root, its deepest point's depth.
KD_N, KD_ROOT, KD_DEPTH = range(3)
N_KD_STATE = 3

# A node of the tree is a point; ``left``/``right`` are its children's rows (-1: none),
# ``split`` the dimension it splits on (left <= its coordinate <= right), and
# ``box_lo``/``box_hi`` the bounding box of its subtree's points, which is what a query
# prunes with (a subtree whose box is farther than the best point so far is skipped).


@njit(cache=True)
def _box_d2(box_lo, box_hi, node, query):
    """The squared distance from ``query`` to ``node``'s subtree's bounding box."""
    total = 0.0
    for j in range(query.shape[0]):
        q = query[j]
        if q < box_lo[node, j]:
            diff = box_lo[node, j] - q
            total += diff * diff
        elif q > box_hi[node, j]:
            diff = q - box_hi[node, j]
            total += diff * diff
    return total


@njit(cache=True)
def _widest(box_lo, box_hi, node):
    best, width = 0, -1.0
    for j in range(box_lo.shape[1]):
        w = box_hi[node, j] - box_lo[node, j]
        if w > width:
            best, width = j, w
    return best


@njit(cache=True)
def kd_insert(points, items, left, right, split, box_lo, box_hi, kstate, point, item, depth_factor):
    """Adds ``point`` (row ``kstate[KD_N]``) below the leaf it falls into.

    The boxes on its path grow to hold it; it splits on the widest dimension of its
    parent's box. A point that lands deeper than ``depth_factor * log2(n) + 8`` has the
    tree rebuilt (:func:`kd_rebuild`).
    """
    n = kstate[KD_N]
    dim = points.shape[1]
    for j in range(dim):
        points[n, j] = point[j]
        box_lo[n, j] = point[j]
        box_hi[n, j] = point[j]
    items[n] = item
    left[n] = -1
    right[n] = -1
    split[n] = 0
    depth = 0
    if n == 0:
        kstate[KD_ROOT] = 0
    else:
        cur = kstate[KD_ROOT]
        while True:
            depth += 1
            for j in range(dim):
                box_lo[cur, j] = min(box_lo[cur, j], point[j])
                box_hi[cur, j] = max(box_hi[cur, j], point[j])
            d = split[cur]
            if point[d] < points[cur, d]:
                if left[cur] < 0:
                    left[cur] = n
                    break
                cur = left[cur]
            else:
                if right[cur] < 0:
                    right[cur] = n
                    break
                cur = right[cur]
        split[n] = _widest(box_lo, box_hi, cur)
    kstate[KD_N] = n + 1
    if depth > kstate[KD_DEPTH]:
        kstate[KD_DEPTH] = depth
        if depth > depth_factor * math.log2(n + 1) + 8:
            kd_rebuild(points, left, right, split, box_lo, box_hi, kstate)


@njit(cache=True)
def kd_nearest(points, items, left, right, split, box_lo, box_hi, root, query, stack, bounds):
    """The row of the point nearest ``query``; among equidistant points the lowest item.

    A depth-first search, the nearer child first, that skips a subtree whose bounding
    box is farther than the best point so far. ``stack`` and ``bounds`` are scratch of
    at least twice the tree's depth plus two.
    """
    dim = points.shape[1]
    best, best_d2 = -1, math.inf
    stack[0], bounds[0] = root, _box_d2(box_lo, box_hi, root, query)
    top = 1
    while top > 0:
        top -= 1
        node, bound = stack[top], bounds[top]
        if bound > best_d2:
            continue
        d2 = 0.0
        for j in range(dim):
            diff = query[j] - points[node, j]
            d2 += diff * diff
        if d2 < best_d2 or (d2 == best_d2 and items[node] < items[best]):
            best, best_d2 = node, d2
        a, b = left[node], right[node]
        da = _box_d2(box_lo, box_hi, a, query) if a >= 0 else math.inf
        db = _box_d2(box_lo, box_hi, b, query) if b >= 0 else math.inf
        if da > db:
            a, b, da, db = b, a, db, da
        if db <= best_d2:  # the farther child waits below the nearer
            stack[top], bounds[top] = b, db
            top += 1
        if da <= best_d2:
            stack[top], bounds[top] = a, da
            top += 1
    return best


@njit(cache=True)
def kd_rebuild(points, left, right, split, box_lo, box_hi, kstate):
    """Rebuilds the tree over its ``kstate[KD_N]`` points: median splits on the widest dimension.

    The answers of :func:`kd_nearest` do not depend on the tree's shape, only the cost
    of finding them.
    """
    n = kstate[KD_N]
    dim = points.shape[1]
    order = np.arange(n)
    made = np.empty(n, dtype=np.int64)  # nodes in the order made: parents before children
    n_made = 0
    work = np.empty((2 * n + 2, 4), dtype=np.int64)  # (lo, hi, depth, parent * 2 + side)
    work[0, 0], work[0, 1], work[0, 2], work[0, 3] = 0, n, 0, -2
    top = 1
    max_depth = 0
    while top > 0:
        top -= 1
        lo, hi, depth, link = work[top, 0], work[top, 1], work[top, 2], work[top, 3]
        if lo >= hi:
            continue
        d, width = 0, -1.0
        for j in range(dim):
            a, b = math.inf, -math.inf
            for i in range(lo, hi):
                v = points[order[i], j]
                a, b = min(a, v), max(b, v)
            if b - a > width:
                d, width = j, b - a
        keys = np.empty(hi - lo)
        for i in range(lo, hi):
            keys[i - lo] = points[order[i], d]
        rank = np.argsort(keys, kind="mergesort")
        rows = order[lo:hi].copy()
        for i in range(hi - lo):
            order[lo + i] = rows[rank[i]]
        mid = (lo + hi) // 2
        node = order[mid]  # (left of it <= its coordinate <= right of it, as insertion keeps)
        split[node], left[node], right[node] = d, -1, -1
        made[n_made] = node
        n_made += 1
        if link == -2:
            kstate[KD_ROOT] = node
        elif link % 2 == 0:
            left[link // 2] = node
        else:
            right[link // 2] = node
        if depth > max_depth:
            max_depth = depth
        work[top, 0], work[top, 1], work[top, 2], work[top, 3] = lo, mid, depth + 1, 2 * node
        top += 1
        work[top, 0], work[top, 1], work[top, 2], work[top, 3] = mid + 1, hi, depth + 1, 2 * node + 1
        top += 1
    for k in range(n_made - 1, -1, -1):  # boxes, children before parents
        node = made[k]
        for j in range(dim):
            box_lo[node, j] = points[node, j]
            box_hi[node, j] = points[node, j]
        for child in (left[node], right[node]):
            if child >= 0:
                for j in range(dim):
                    box_lo[node, j] = min(box_lo[node, j], box_lo[child, j])
                    box_hi[node, j] = max(box_hi[node, j], box_hi[child, j])
    kstate[KD_DEPTH] = max_depth


class IncrementalKDIndex(NearestNeighbors):
    """An exact nearest-neighbour index: a k-d tree that grows one point at a time.

    Each point becomes a node below the leaf it falls into (splits cycle through the
    dimensions with depth), so adding costs ``O(depth)`` and nothing is rebuilt while
    the tree stays shallow; when an insertion lands deeper than
    ``depth_factor * log2(n) + 8`` the tree is rebuilt with median splits. Among
    equidistant points the one added first wins, whatever the tree's shape, so the
    answers depend only on the points added. Compiled (numba): the compiled planner
    queries and extends it inside its kernel. ``remove`` is not supported.
    """

    def __init__(self, dim: int, capacity: int = 1024, *, depth_factor: float = 3.0) -> None:
        super().__init__(dim, capacity)
        self.depth_factor = float(depth_factor)
        cap = self._points.shape[0]
        self._left = np.empty(cap, dtype=np.int64)
        self._right = np.empty(cap, dtype=np.int64)
        self._split = np.empty(cap, dtype=np.int64)
        self._stack = np.empty(cap + 2, dtype=np.int64)
        self._bounds = np.empty(cap + 2)
        self._lo = np.empty((cap, dim))
        self._hi = np.empty((cap, dim))
        self._state = np.zeros(N_KD_STATE, dtype=np.int64)  # (n, root, max depth)

    def _reserve(self, n: int) -> None:
        super()._reserve(n)
        cap = self._points.shape[0]
        if self._left.shape[0] < cap:
            grow = cap - self._left.shape[0]
            self._left = np.concatenate([self._left, np.empty(grow, dtype=np.int64)])
            self._right = np.concatenate([self._right, np.empty(grow, dtype=np.int64)])
            self._split = np.concatenate([self._split, np.empty(grow, dtype=np.int64)])
            self._stack = np.empty(cap + 2, dtype=np.int64)
            self._bounds = np.empty(cap + 2)
            self._lo = np.concatenate([self._lo, np.empty((grow, self.dim))])
            self._hi = np.concatenate([self._hi, np.empty((grow, self.dim))])

    def add(self, point: np.ndarray, item: int) -> None:
        self._reserve(1)
        point = np.asarray(point, dtype=np.float64)
        kd_insert(
            self._points,
            self._items,
            self._left,
            self._right,
            self._split,
            self._lo,
            self._hi,
            self._state,
            point,
            item,
            self.depth_factor,
        )
        self._n = int(self._state[KD_N])

    def add_batch(self, points: np.ndarray, items: np.ndarray) -> None:
        for p, i in zip(points, items, strict=True):
            self.add(p, int(i))

    def remove(self, item: int) -> None:
        raise NotImplementedError("IncrementalKDIndex does not remove points (use KDTreeIndex)")

    def nearest(self, query: np.ndarray) -> int:
        self._check_not_empty()
        row = kd_nearest(
            self._points,
            self._items,
            self._left,
            self._right,
            self._split,
            self._lo,
            self._hi,
            int(self._state[KD_ROOT]),
            np.asarray(query, dtype=np.float64),
            self._stack,
            self._bounds,
        )
        return int(self._items[row])

    @property
    def depth(self) -> int:
        """The depth of the deepest point (the root's is 0)."""
        return int(self._state[KD_DEPTH])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if len(state.get("removed", ())):
            raise ValueError("the saved index has removed points, which IncrementalKDIndex does not support")
        self._state[:] = 0
        super().load_state_dict(state)

    def _synced(self) -> None:
        """After the kernel added points: the count the base class keeps (``_sqnorm`` goes unused)."""
        self._n = int(self._state[KD_N])
