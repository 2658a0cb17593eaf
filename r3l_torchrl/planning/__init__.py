"""The R3L planner and its parts (samplers, success criteria, tree, nearest neighbours)."""

from __future__ import annotations

from r3l_torchrl.planning.batched import (
    BatchedR3LPlanner,
    BatchPropagator,
    ClassicBatchPropagator,
    EnvPropagator,
    make_propagator,
)
from r3l_torchrl.planning.config import DEFAULT_STEER_STEP, LOCAL_POLICIES, OptionError, PlannerConfig
from r3l_torchrl.planning.factory import make_local_policy, make_planner, planner_config
from r3l_torchrl.planning.goal_index import GoalSubspaceIndex
from r3l_torchrl.planning.nearest import BruteForceIndex, KDForestIndex, KDTreeIndex, NearestNeighbors
from r3l_torchrl.planning.rrt import GoalConnectPlanner, PlannerResult, PlannerStatus, R3LPlanner
from r3l_torchrl.planning.samplers import (
    GoalAtRest,
    GoalBiasedSampler,
    GoalReached,
    MinReturn,
    StateSampler,
    SuccessCriterion,
    UniformSampler,
    task_success,
)
from r3l_torchrl.planning.tree import SearchTree

__all__ = [
    "DEFAULT_STEER_STEP",
    "LOCAL_POLICIES",
    "OptionError",
    "PlannerConfig",
    "planner_config",
    "BatchPropagator",
    "BatchedR3LPlanner",
    "BruteForceIndex",
    "ClassicBatchPropagator",
    "EnvPropagator",
    "GoalAtRest",
    "GoalConnectPlanner",
    "GoalSubspaceIndex",
    "GoalBiasedSampler",
    "GoalReached",
    "KDForestIndex",
    "KDTreeIndex",
    "MinReturn",
    "NearestNeighbors",
    "PlannerResult",
    "PlannerStatus",
    "R3LPlanner",
    "SearchTree",
    "StateSampler",
    "SuccessCriterion",
    "UniformSampler",
    "make_local_policy",
    "make_planner",
    "make_propagator",
    "task_success",
]
