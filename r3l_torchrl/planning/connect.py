"""RRT-Connect's greedy goal extension on R3L's planner (``PlannerConfig.goal_connect``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from r3l_torchrl.planning.rrt import R3LPlanner

__all__ = ["GoalConnectPlanner"]


@dataclass
class _Connect:
    """A goal connect in progress: its goal sample, steering subspace, steps left, best gap."""

    s_rand: np.ndarray
    subspace: np.ndarray | None
    left: int
    best: float

    def state_dict(self) -> dict[str, Any]:
        return {"s_rand": self.s_rand.copy(), "subspace": self.subspace, "left": self.left, "best": self.best}


class GoalConnectPlanner(R3LPlanner):
    """:class:`R3LPlanner` with RRT-Connect's greedy goal extension (``goal_connect=K``).

    After an extension toward a goal-biased sample, up to ``K`` more iterations extend
    the newest node toward the same sample, for as long as each new node is closer to it
    in the goal dimensions. Every such step is an iteration of its own (one timestep,
    the local policy updated), so budgets, resumption and batching of ``run`` calls are
    unaffected. Measured in ``docs/planner.md``.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._goal_dims = np.asarray(self.task.goal_dims, dtype=np.int64)
        self._connect: _Connect | None = None

    def start(self, *, seed: int, start_snapshot: np.ndarray | None = None) -> np.ndarray:
        self._connect = None
        return super().start(seed=seed, start_snapshot=start_snapshot)

    def _choose(self, rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        step = self._connect_step() if self._connect is not None else None
        return self._target(rng) if step is None else step

    def _targeted(self, s_rand: np.ndarray, goal_dims: np.ndarray | None, subspace: np.ndarray | None) -> None:
        if goal_dims is not None:
            self._connect = _Connect(s_rand, subspace, self.config.goal_connect, np.inf)

    def _connect_step(self) -> tuple[int, np.ndarray, np.ndarray] | None:
        """The next extension of a goal connect in progress, or ``None`` if it has ended."""
        c = self._connect
        node = self._env_at
        ended = node < 0 or bool(self._grown.terminated[node] or self._grown.truncated[node])
        if c is None or c.left == 0 or ended:
            self._connect = None
            return None
        gap = self._norm[node, self._goal_dims] - c.s_rand[self._goal_dims]
        distance = float(np.sqrt(gap @ gap))
        if distance >= c.best:
            self._connect = None
            return None
        c.best, c.left = distance, c.left - 1
        return node, *self._steer(c.s_rand, node, c.subspace)

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        if self.tree is not None:
            state["connect"] = None if self._connect is None else self._connect.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        if "tree" in state:
            connect = state["connect"]
            self._connect = None if connect is None else _Connect(**connect)
