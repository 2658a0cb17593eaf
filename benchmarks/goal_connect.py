"""The planner's greedy goal extension (``goal_connect=K``) against the paper's planner.

Learned pi_l, goal bias 0.05, budget 50k: the same seeds with each ``K`` in one run, so
the ratios compare like with like. Table 1's 20-seed cells are dominated by a few long
runs on Reacher (standard deviation about the mean), so Reacher gets more seeds here.
Reports mean timesteps with their standard error, the median, and each ``K``'s mean
over ``K=0``'s. Writes ``benchmarks/results/goal_connect.json``.

    python benchmarks/goal_connect.py
    python benchmarks/goal_connect.py --tasks r3l/ReacherSparse-v0 --seeds 200 --connect 0 3
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from _common import write_result
from table1 import one_run

from r3l_torchrl.planning import DEFAULT_STEER_STEP, PlannerConfig

DEFAULT_SEEDS = {"r3l/ReacherSparse-v0": 200}
TASKS = [
    "r3l/MountainCarSparse-v0",
    "r3l/PendulumSparse-v0",
    "r3l/AcrobotSparse-v0",
    "r3l/CartpoleSwingupSparse-v0",
    "r3l/ReacherSparse-v0",
]


def seeded_row(
    pool: ProcessPoolExecutor,
    task_id: str,
    n: int,
    budget: int,
    label: str,
    *,
    goal_subspace: bool = False,
    goal_connect: int = 0,
    goal_lookahead: float = 0.0,
    goal_tries: int = 0,
    policy: str = "blr",
    policy_kwargs: dict | None = None,
) -> dict:
    """Seeds ``0..n-1`` of one planner setting (goal bias 0.05; ``policy``: pi_l, by
    default the paper's learned one, ``policy_kwargs`` its constructor's): mean
    timesteps (failures at the budget), its standard error, median, success rate."""
    t = time.perf_counter()
    planner = PlannerConfig(
        budget=budget,
        p_g=0.05,
        local_policy=policy,
        local_policy_kwargs=(policy_kwargs or {}) if policy != "random" else {},
        goal_subspace=goal_subspace,
        goal_connect=goal_connect,
        goal_lookahead=goal_lookahead,
        goal_tries=goal_tries,
    )
    runs = list(pool.map(one_run, [task_id] * n, [planner] * n, range(n)))
    ts = np.array([r["timesteps"] for r in runs], dtype=float)
    row = {
        "seeds": n,
        "success_rate": float(np.mean([r["success"] for r in runs])),
        "timesteps_mean": round(float(ts.mean()), 1),
        "timesteps_sem": round(float(ts.std(ddof=1) / np.sqrt(n)), 1),
        "timesteps_median": float(np.median(ts)),
    }
    print(
        f"{task_id:32s} {label:14s} {row['timesteps_mean']:8.1f} +- {row['timesteps_sem']:6.1f}  "
        f"median {row['timesteps_median']:7.0f}  success {row['success_rate']:.0%}  "
        f"({time.perf_counter() - t:.0f} s)",
        flush=True,
    )
    return row


def seeded_parser(doc: str, tasks: list[str]) -> argparse.ArgumentParser:
    """The arguments every same-seeds comparison takes: tasks, seeds, budget, workers."""
    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=tasks)
    parser.add_argument("--seeds", type=int, default=None, help="seeds per task (default 20; Reacher 200)")
    parser.add_argument("--budget", type=int, default=50_000)
    parser.add_argument("--workers", type=int, default=2)
    return parser


def check_seeds(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    if args.seeds is not None and args.seeds < 2:
        parser.error(f"--seeds must be >= 2, got {args.seeds}")


def write_seeded(name: str, budget: int, tasks: dict) -> None:
    """``results/<name>.json``: the shared settings and each task's rows."""
    path = write_result(
        name,
        {
            "settings": {"p_g": 0.05, "local_policy": "blr", "budget": budget, "steer_step": DEFAULT_STEER_STEP},
            "tasks": tasks,
        },
    )
    print(f"wrote {path}")


def main() -> None:
    parser = seeded_parser(__doc__, TASKS)
    parser.add_argument("--connect", type=int, nargs="*", default=[0, 3, 10])
    args = parser.parse_args()
    if any(k < 0 for k in args.connect) or 0 not in args.connect:
        parser.error("--connect takes values >= 0 and must include 0 (the reference)")
    check_seeds(parser, args)
    out = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for task_id in args.tasks:
            n = args.seeds or DEFAULT_SEEDS.get(task_id, 20)
            rows = {k: seeded_row(pool, task_id, n, args.budget, f"K={k}", goal_connect=k) for k in args.connect}
            for k in args.connect:
                rows[k]["mean_over_k0"] = round(rows[k]["timesteps_mean"] / rows[0]["timesteps_mean"], 3)
            out[task_id] = {str(k): v for k, v in rows.items()}
    write_seeded("goal_connect", args.budget, out)


if __name__ == "__main__":
    main()
