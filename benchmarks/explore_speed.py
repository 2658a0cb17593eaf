"""Exploration speed: wall time per R3L iteration, as ratios measured in one run.

* ``per_iteration_over_step_restore``: per-iteration wall time over the raw simulator's
  restore-plus-step time (``env_throughput``'s limit, re-measured here), per task.
  Target on the MuJoCo tasks: at most 2.
* ``speedup_over_authors``: the authors' implementation took 2-9 ms per iteration on
  these tasks on this kind of machine; target at least 10x, against 2 ms.
* ``tree_scaling``: per-iteration cost on a 100k-node tree over that on a ~1k-node tree
  (searches that never succeed, so the trees keep growing; timed windows alternate
  between the two trees so that both see the same load). Target at most 1.5.

For the first two, ``--repeats`` windows of each alternate per task (fresh planners),
and the medians are kept.

    python benchmarks/explore_speed.py
    python benchmarks/explore_speed.py --quick
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
from _common import write_result
from env_throughput import step_restore_rate

import r3l_torchrl
from r3l_torchrl.envs import get_task
from r3l_torchrl.planning import MinReturn, R3LPlanner, make_planner

AUTHORS_MS_PER_ITERATION = (2.0, 9.0)
NEVER = MinReturn(float("inf"))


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
        its, srs = [], []
        for _ in range(args.repeats):  # alternating windows: the machine's speed drifts
            its.append(per_iteration_us(task_id, n))
            srs.append(1e6 / step_restore_rate(task_id, n))
        it_us, sr_us = float(np.median(its)), float(np.median(srs))
        rows[task_id] = {
            "iterations": n,
            "windows_us_per_iteration": [round(x, 1) for x in its],
            "us_per_iteration": round(it_us, 2),
            "step_restore_us": round(sr_us, 2),
            "per_iteration_over_step_restore": round(it_us / sr_us, 3),
            "speedup_over_authors": round(AUTHORS_MS_PER_ITERATION[0] * 1e3 / it_us, 1),
        }
        print(f"{task_id:32s} {it_us:8.1f} us/iter  step+restore {sr_us:7.1f} us  "
              f"ratio {it_us / sr_us:5.2f}  vs authors x{rows[task_id]['speedup_over_authors']}")
    big = 20_000 if args.quick else 100_000
    scaling = [tree_scaling(t, big, 300) for t in ("r3l/PendulumSparse-v0", "r3l/ReacherSparse-v0")]
    for s in scaling:
        print(f"{s['task']:32s} {s['nodes_small']} nodes {s['us_per_iteration_small']} us, "
              f"{s['nodes_big']} nodes {s['us_per_iteration_big']} us, ratio {s['ratio']}")
    path = write_result("explore_speed", {"tasks": rows, "tree_scaling": scaling,
                                          "authors_ms_per_iteration": AUTHORS_MS_PER_ITERATION,
                                          "quick": args.quick})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
