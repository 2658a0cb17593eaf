"""Exploration speed: wall time per R3L iteration beside its parts, measured in one run.

* ``us_per_iteration`` and ``per_iteration_over_step_restore``: per-iteration wall time
  of a search that never stops at the goal (a fresh planner each window), over the raw
  simulator's restore-plus-step time (``env_throughput``'s limit, re-measured here).
  Target on the MuJoCo tasks: at most 2.
* ``parts_us``: what one iteration is made of, each timed alone in the same windows on
  the planner's own objects once its tree has grown (copies, so the planner is not
  changed): ``sample`` (the goal-biased state sample), ``nearest`` (the nearest-node
  query), ``featurise`` (the local policy's features of ``[s, delta]``), ``act``
  (features, the posterior mean and variance, the draw), ``update`` (features and the
  posterior's rank-1 update) and ``blr_update`` (the rank-1 update alone).
  ``parts_sum_us`` adds the parts an iteration runs (sample, nearest, act, update) and
  ``step_restore_us``; the rest of ``us_per_iteration`` is the planner's own bookkeeping.
* ``authors_reference``: the authors' exploration code (ICRA-2021/p2d2,
  R3L_exploration) measured side by side with this project on this machine type, as
  dated figures with their method (not re-measured here; issue 31). This run's ratio to
  them is ``authors_reference_over_ours`` (a comparison across runs: indicative only).
* ``tree_scaling``: per-iteration cost on a 100k-node tree over that on a ~1k-node tree
  (searches that never succeed, so the trees keep growing; timed windows alternate
  between the two trees so that both see the same load). Target at most 1.5.

``--repeats`` windows alternate per task and the medians are kept.

    python benchmarks/explore_speed.py
    python benchmarks/explore_speed.py --quick
"""

from __future__ import annotations

import argparse
import copy
import time

import gymnasium as gym
import numpy as np
from _common import write_result
from env_throughput import step_restore_rate

import r3l_torchrl
from r3l_torchrl.envs import get_task
from r3l_torchrl.planning import MinReturn, R3LPlanner, make_planner

NEVER = MinReturn(float("inf"))

#: The authors' code, measured side by side with this project (issue 31's table).
AUTHORS_REFERENCE = {
    "date": "2026-12-17",
    "method": "the authors' R3L_exploration (ICRA-2021/p2d2), patched only for today's NumPy and without "
              "mujoco-py, and this project, each pinned to one core with one BLAS thread, goal success off "
              "so both run exactly N iterations, 5 alternating windows of fresh processes, only the loop "
              "timed; medians over trees of up to ~3k nodes (Acrobot: 10k iterations)",
    "ms_per_iteration": {"r3l/MountainCarSparse-v0": 0.872, "r3l/PendulumSparse-v0": 0.981,
                         "r3l/AcrobotSparse-v0": 1.071},
    "this_project_ms_per_iteration_then": {"r3l/MountainCarSparse-v0": 0.197, "r3l/PendulumSparse-v0": 0.210,
                                           "r3l/AcrobotSparse-v0": 0.275},
}


def _planner(task_id: str, seed: int = 0, success=None) -> R3LPlanner:
    planner = make_planner(gym.make(task_id).unwrapped, get_task(task_id), seed=seed, success=success)
    planner.start(seed=seed)
    return planner


def per_iteration_us(task_id: str, iterations: int) -> float:
    """Mean wall time per iteration of a search that does not stop at the goal."""
    planner = _planner(task_id, success=NEVER)
    planner.run(min(200, iterations))  # warm-up
    t = time.perf_counter()
    done = planner.run(iterations)
    return (time.perf_counter() - t) / done * 1e6


def _timed(call, n: int) -> float:
    """Microseconds per call of ``call(i)`` over ``n`` calls."""
    t = time.perf_counter()
    for i in range(n):
        call(i)
    return (time.perf_counter() - t) / n * 1e6


def parts_us(task_id: str, nodes: int, n: int) -> dict[str, float]:
    """Each part of an iteration timed alone, on copies of a planner's objects at ``nodes`` nodes."""
    planner = _planner(task_id, success=NEVER)
    planner.run(nodes)
    rng = np.random.default_rng(0)
    d = planner.task.state_dim
    picks = rng.integers(0, len(planner.tree), size=n)
    states = planner.task.normalize(planner.tree.observation[picks].astype(np.float64))  # the planner's space
    deltas = rng.uniform(-1, 1, (n, d)) * 0.3 / np.sqrt(d)
    x = np.concatenate([states, deltas], axis=-1)
    queries = rng.uniform(-1, 1, (n, d))
    sampler, index = copy.deepcopy(planner.sampler), copy.deepcopy(planner.index)
    policy = copy.deepcopy(planner.local_policy)
    actions = np.stack([policy.act(states[i], deltas[i], rng) for i in range(n)]).astype(np.float64)
    phis = policy.features(x)
    sample_rng = np.random.default_rng(1)
    return {
        "sample": _timed(lambda i: sampler.sample(sample_rng), n),
        "nearest": _timed(lambda i: index.nearest(queries[i]), n),
        "featurise": _timed(lambda i: policy.features(x[i]), n),
        "act": _timed(lambda i: policy.act(states[i], deltas[i], rng), n),
        "update": _timed(lambda i: policy.update(states[i], deltas[i], actions[i]), n),
        "blr_update": _timed(lambda i: policy.model.update(phis[i], actions[i]), n),
    }


def tree_scaling(task_id: str, big: int, window: int, rounds: int = 7) -> dict:
    """Per-iteration cost on a ``big``-node tree over that on a ~1k-node tree.

    Both trees are grown first; then timed windows alternate between them, so that
    both see the same machine load, and the medians are compared.
    """
    small_p, big_p = _planner(task_id, success=NEVER), _planner(task_id, success=NEVER, seed=1)
    small_p.run(1000)
    big_p.run(big)
    times: dict[str, list[float]] = {"small": [], "big": []}
    for _ in range(rounds):
        for name, planner in (("small", small_p), ("big", big_p)):
            t = time.perf_counter()
            planner.run(window)
            times[name].append((time.perf_counter() - t) / window * 1e6)
    small_us, big_us = float(np.median(times["small"])), float(np.median(times["big"]))
    return {
        "task": task_id,
        "nodes_small": len(small_p.tree),
        "nodes_big": len(big_p.tree),
        "us_per_iteration_small": round(small_us, 2),
        "us_per_iteration_big": round(big_us, 2),
        "ratio": round(big_us / small_us, 3),
        "windows": {k: [round(x, 1) for x in v] for k, v in times.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(r3l_torchrl.TASK_IDS))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3,
                        help="alternating windows per task (medians kept)")
    args = parser.parse_args()
    rows = {}
    for task_id in args.tasks:
        heavy = "Fetch" in task_id or "Hand" in task_id
        n = (300 if heavy else 3000) if args.quick else (1500 if heavy else 20_000)
        its, srs, parts = [], [], []
        for _ in range(args.repeats):  # alternating windows: the machine's speed drifts
            its.append(per_iteration_us(task_id, n))
            srs.append(1e6 / step_restore_rate(task_id, n))
            parts.append(parts_us(task_id, min(n, 5000), min(n, 2000)))
        it_us, sr_us = float(np.median(its)), float(np.median(srs))
        part = {k: round(float(np.median([p[k] for p in parts])), 2) for k in parts[0]}
        ran = ("sample", "nearest", "act", "update")
        rows[task_id] = {
            "iterations": n,
            "windows_us_per_iteration": [round(x, 1) for x in its],
            "us_per_iteration": round(it_us, 2),
            "step_restore_us": round(sr_us, 2),
            "per_iteration_over_step_restore": round(it_us / sr_us, 3),
            "parts_us": part,
            "parts_sum_us": round(sum(part[k] for k in ran) + sr_us, 2),  # (and the restore-plus-step)
            "parts_tree_nodes": min(n, 5000),
        }
        ref = AUTHORS_REFERENCE["ms_per_iteration"].get(task_id)
        if ref is not None:
            rows[task_id]["authors_reference_over_ours"] = round(ref * 1e3 / it_us, 2)
        print(f"{task_id:32s} {it_us:8.1f} us/iter  step+restore {sr_us:7.1f} us  ratio {it_us / sr_us:5.2f}  "
              f"parts {part} (sum {rows[task_id]['parts_sum_us']})")
    big = 20_000 if args.quick else 100_000
    scaling = [tree_scaling(t, big, 300) for t in ("r3l/PendulumSparse-v0", "r3l/ReacherSparse-v0")]
    for s in scaling:
        print(f"{s['task']:32s} {s['nodes_small']} nodes {s['us_per_iteration_small']} us, "
              f"{s['nodes_big']} nodes {s['us_per_iteration_big']} us, ratio {s['ratio']}")
    path = write_result("explore_speed", {"tasks": rows, "tree_scaling": scaling,
                                          "authors_reference": AUTHORS_REFERENCE, "quick": args.quick})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
