"""The R3L planner and its parts (samplers, success criteria, tree, nearest neighbours)."""

from __future__ import annotations

from r3l_torchrl._lazy import lazy_exports

# name -> the module that defines it (imported on first use)
_NAMES = {
    "BatchPropagator": "batched",
    "BatchedR3LPlanner": "batched",
    "BruteForceIndex": "nearest",
    "ClassicBatchPropagator": "batched",
    "DEFAULT_STEER_STEP": "config",
    "EnvPropagator": "batched",
    "GoalAtRest": "samplers",
    "GoalBiasedSampler": "samplers",
    "GoalConnectPlanner": "connect",
    "GoalReached": "samplers",
    "GoalSubspaceIndex": "goal_index",
    "KDForestIndex": "nearest",
    "KDTreeIndex": "nearest",
    "LOCAL_POLICIES": "config",
    "MinReturn": "samplers",
    "NearestNeighbors": "nearest",
    "OptionError": "config",
    "PlannerConfig": "config",
    "PlannerResult": "rrt",
    "PlannerStatus": "rrt",
    "R3LPlanner": "rrt",
    "SearchTree": "tree",
    "StateSampler": "samplers",
    "SuccessCriterion": "samplers",
    "UniformSampler": "samplers",
    "make_local_policy": "factory",
    "make_planner": "factory",
    "make_propagator": "batched",
    "planner_config": "factory",
    "task_success": "samplers",
}

__getattr__, __dir__ = lazy_exports(__name__, _NAMES)

__all__ = [
    "BatchPropagator",
    "BatchedR3LPlanner",
    "BruteForceIndex",
    "ClassicBatchPropagator",
    "DEFAULT_STEER_STEP",
    "EnvPropagator",
    "GoalAtRest",
    "GoalBiasedSampler",
    "GoalConnectPlanner",
    "GoalReached",
    "GoalSubspaceIndex",
    "KDForestIndex",
    "KDTreeIndex",
    "LOCAL_POLICIES",
    "MinReturn",
    "NearestNeighbors",
    "OptionError",
    "PlannerConfig",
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
    "planner_config",
    "task_success",
]
