"""Table 1 of the paper, rerun: R3L exploration with and without goal bias and a learned pi_l.

MountainCar, Pendulum, Acrobot, Cartpole Swingup and Reacher x {goal bias 0.05,
unbiased} x {learned, random pi_l} x 20 seeded runs, budget 50k timesteps; Fetch Reach
and Hand Reach too (no paper numbers). Reports success rate, mean and std of timesteps
(failed runs counted at the budget, as the authors did, and separately over successes)
and of trajectory length, beside the paper's numbers. Writes
``benchmarks/results/table1.json`` and ``table1.md``.

Cells are cached as they finish (``table1.partial.json``, written atomically), so an
interrupted run continues where it stopped; ``--fresh`` starts over.

    python benchmarks/table1.py --workers 2
    python benchmarks/table1.py --tasks r3l/MountainCarSparse-v0 --runs 5

``--goal-connect K`` runs the planner with RRT-Connect's greedy goal extension (not the
paper's algorithm; see :class:`r3l_torchrl.planning.R3LPlanner`) and writes
``table1-connectK.json`` / ``.md`` beside the paper-algorithm table. ``--goal-at-rest V``
counts success only at a goal state whose velocities are all within ``V`` of zero (see
:class:`r3l_torchrl.planning.GoalAtRest`; for the tasks whose goal must be held:
``--tasks r3l/PendulumSparse-v0 r3l/CartpoleSwingupSparse-v0``) and writes
``table1-restV.json`` / ``.md``. ``--expand-batch B`` expands B nodes per iteration
(:mod:`r3l_torchrl.planning.batched`; B = 1 is the paper's planner) and writes
``table1-batchB.json`` / ``.md``. ``--goal-subspace`` adds ``-subspace`` to the name,
``--goal-lookahead L`` (with it) ``-laL``, a non-default ``--steer-step S``
``-steerS``, ``--lengthscale L`` and ``--random-prob P`` (the learned pi_l's;
random-pi_l cells are unaffected) ``-lsL`` and ``-rpP``, ``--goal-tries K`` (with
``--goal-subspace``) ``-triesK``, and ``--local-policy residual`` (the learned cells
then run :class:`r3l_torchrl.modules.ResidualBLRLocalPolicy` instead of the paper's
pi_l; beside the paper's learned column) ``-residual``; the options combine
(``table1-connect10-subspace``, ``table1-subspace-la1-batch32``,
``table1-subspace-tries10-residual``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor

import gymnasium as gym
import numpy as np
from _common import RESULTS, write_json, write_result, write_text

import r3l_torchrl
from r3l_torchrl.config import add_dataclass_arguments, config_from_args
from r3l_torchrl.envs import get_task
from r3l_torchrl.modules.local_policy import BLRLocalPolicy
from r3l_torchrl.planning import DEFAULT_STEER_STEP, OptionError, PlannerConfig, make_planner

# (|tau| mean, std, timesteps mean, std) per (p_g, pi_l), from the paper's Table 1.
PAPER = {
    "r3l/MountainCarSparse-v0": {
        (0.05, "blr"): (84.75, 5.47, 895.65, 190.70),
        (0.05, "random"): (131.90, 17.91, 4303.80, 681.60),
        (0.0, "blr"): (86.75, 11.82, 928.90, 204.0),
        (0.0, "random"): (139.85, 18.79, 4447.55, 417.10),
    },
    "r3l/PendulumSparse-v0": {
        (0.05, "blr"): (73.10, 12.86, 1108.65, 155.29),
        (0.05, "random"): (75.35, 14.50, 2171.95, 381.20),
        (0.0, "blr"): (67.05, 15.30, 1221.35, 216.14),
        (0.0, "random"): (77.90, 12.62, 2349.20, 249.26),
    },
    "r3l/AcrobotSparse-v0": {
        (0.05, "blr"): (177.55, 20.66, 15422.00, 2624.16),
        (0.05, "random"): (163.95, 19.19, 12675.20, 2652.39),
        (0.0, "blr"): (173.5, 24.22, 15792.65, 3182.77),
        (0.0, "random"): (169.05, 17.07, 13133.55, 2060.51),
    },
    "r3l/CartpoleSwingupSparse-v0": {
        (0.05, "blr"): (217.35, 53.09, 17502.75, 13923.82),
        (0.05, "random"): (319.20, 58.78, 27186.70, 12246.32),
        (0.0, "blr"): (235.70, 70.06, 23456.25, 16792.11),
        (0.0, "random"): (348.35, 80.09, 34482.20, 12034.27),
    },
    "r3l/ReacherSparse-v0": {
        (0.05, "blr"): (32.70, 13.55, 1445.80, 1314.48),
        (0.05, "random"): (22.05, 8.81, 838.85, 846.94),
        (0.0, "blr"): (32.25, 12.05, 1423.00, 1030.07),
        (0.0, "random"): (25.30, 11.02, 1034.55, 1208.67),
    },
}
CONFIGS = [(0.05, "blr"), (0.05, "random"), (0.0, "blr"), (0.0, "random")]


def one_run(task_id: str, planner: PlannerConfig, seed: int) -> dict:
    env = gym.make(task_id).unwrapped
    planner_ = make_planner(env, get_task(task_id), planner, seed=seed)
    planner_.start(seed=seed)
    t = time.perf_counter()
    res = planner_.solve(planner.budget)
    wall = time.perf_counter() - t
    return {
        "seed": seed,
        "success": res.solved,
        "timesteps": res.timesteps,
        "trajectory_length": res.trajectory_length,
        "wall_seconds": round(wall, 3),
    }


def _stats(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return float(np.mean(values)), float(np.std(values))


def summarise(runs: list[dict]) -> dict:
    ok = [r for r in runs if r["success"]]
    ts_mean, ts_std = _stats([r["timesteps"] for r in runs])
    ok_mean, _ = _stats([r["timesteps"] for r in ok])
    len_mean, len_std = _stats([r["trajectory_length"] for r in ok])
    return {
        "runs": len(runs),
        "success_rate": len(ok) / len(runs),
        "timesteps_mean": ts_mean,
        "timesteps_std": ts_std,
        "timesteps_mean_successes": ok_mean,
        "trajectory_length_mean": len_mean,
        "trajectory_length_std": len_std,
        "us_per_timestep": 1e6 * sum(r["wall_seconds"] for r in runs) / max(1, sum(r["timesteps"] for r in runs)),
    }


def _fmt(mean: float | None, std: float | None) -> str:
    return "-" if mean is None else f"{mean:.0f} ± {std:.0f}" if mean >= 100 else f"{mean:.1f} ± {std:.1f}"


def markdown(cells: dict) -> str:
    lines = [
        "| task | goal bias | pi_l | success | timesteps (ours) | timesteps (paper) | length (ours) | length (paper) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, c in cells.items():
        task_id, p_g, policy = key.split("|")
        paper = PAPER.get(task_id, {}).get((float(p_g), "random" if policy == "random" else "blr"))
        label = {"blr": "learned", "residual": "learned (residual)"}.get(policy, policy)
        lines.append(
            f"| {task_id.split('/')[1]} | {p_g} | {label} "
            f"| {c['success_rate']:.0%} | {_fmt(c['timesteps_mean'], c['timesteps_std'])} "
            f"| {_fmt(paper[2], paper[3]) if paper else '-'} "
            f"| {_fmt(c['trajectory_length_mean'], c['trajectory_length_std'])} "
            f"| {_fmt(paper[0], paper[1]) if paper else '-'} |"
        )
    return "\n".join(lines)


def targets(cells: dict, learned: str = "blr") -> dict:
    """The issue's targets, checked on the learned (``learned``: its name), goal-biased cells."""
    out = {}
    for task_id, paper in PAPER.items():
        key = f"{task_id}|0.05|{learned}"
        if key not in cells:
            continue
        ours = cells[key]["timesteps_mean"]
        best_paper = min(paper[(0.05, "blr")][2], paper[(0.05, "random")][2])
        out[task_id] = {
            "ours": round(ours, 1),
            "paper_learned": paper[(0.05, "blr")][2],
            "paper_best": best_paper,
            "at_most_paper_learned": ours <= paper[(0.05, "blr")][2],
            "beats_paper_best": ours < best_paper,
        }
    out["every_run_succeeds"] = all(c["success_rate"] == 1.0 for c in cells.values())
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(r3l_torchrl.TASK_IDS))
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--robotics-runs", type=int, default=5, help="runs per cell for Fetch and Hand (1 ms per step)")
    parser.add_argument(
        "--robotics-configs",
        type=int,
        default=2,
        help="how many of the four configs to run on Fetch and Hand (biased first)",
    )
    # The planner's options, as r3l explore takes them (p_g and pi_l are the cells';
    # --local-policy names the learned cells' pi_l).
    add_dataclass_arguments(parser, PlannerConfig, exclude=("p_g",))
    parser.add_argument(
        "--lengthscale",
        type=float,
        default=None,
        help="the learned pi_l's feature lengthscale (default 0.3, the paper's)",
    )
    parser.add_argument(
        "--random-prob",
        type=float,
        default=None,
        help="the learned pi_l's share of uniform random actions (default 0.2)",
    )
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fresh", action="store_true", help="ignore cached cells")
    parser.add_argument(
        "--cached-only", action="store_true", help="report the cached cells and run nothing (cells not run are listed)"
    )
    args = parser.parse_args()

    try:
        base = config_from_args(PlannerConfig, args)
    except OptionError as e:
        parser.error(e.as_flags())
    if base.local_policy == "random":
        parser.error("--local-policy names the learned cells' pi_l: blr or residual")
    policy_kwargs = {
        k: v for k, v in (("lengthscale", args.lengthscale), ("random_prob", args.random_prob)) if v is not None
    }
    try:  # the learned pi_l's own checks, here rather than in every worker
        BLRLocalPolicy(1, np.array([-1.0]), np.array([1.0]), **policy_kwargs)
    except ValueError as e:
        parser.error(f"--lengthscale / --random-prob: {e}")
    if policy_kwargs and base.local_policy != "blr":
        parser.error(
            f"--lengthscale / --random-prob are the paper's pi_l's: not with --local-policy {base.local_policy}"
        )
    for task_id in args.tasks:  # the options r3l explore checks, with its messages
        try:
            base.check_task(get_task(task_id))
        except OptionError as e:
            parser.error(f"{task_id}: {e.as_flags()}")
    args.learned_policy = base.local_policy
    settings = {"budget": args.budget, "steer_step": args.steer_step, "goal_subspace": args.goal_subspace}
    name = "table1"
    if args.goal_connect:
        settings["goal_connect"] = args.goal_connect
        name = f"table1-connect{args.goal_connect}"
    if args.goal_at_rest:
        settings["goal_at_rest"] = args.goal_at_rest
        name = f"{name}-rest{args.goal_at_rest:g}"
    if args.steer_step != DEFAULT_STEER_STEP:
        name = f"{name}-steer{'none' if args.steer_step is None else format(args.steer_step, 'g')}"
    if args.goal_subspace:
        name = f"{name}-subspace"
    if args.goal_lookahead:
        settings["goal_lookahead"] = args.goal_lookahead
        name = f"{name}-la{args.goal_lookahead:g}"
    if args.goal_tries:
        settings["goal_tries"] = args.goal_tries
        name = f"{name}-tries{args.goal_tries}"
    if args.expand_batch > 1:
        settings["expand_batch"] = args.expand_batch
        name = f"{name}-batch{args.expand_batch}"
    if args.lengthscale is not None:
        name = f"{name}-ls{args.lengthscale:g}"
    if args.random_prob is not None:
        name = f"{name}-rp{args.random_prob:g}"
    if args.learned_policy != "blr":
        settings["learned_policy"] = args.learned_policy
        name = f"{name}-{args.learned_policy}"
    if policy_kwargs:
        settings["local_policy_kwargs"] = policy_kwargs
    partial = RESULTS / f"{name}.partial.json"
    cache = {}
    if partial.exists() and not args.fresh:
        saved = json.loads(partial.read_text())
        if saved.get("settings") == settings:
            cache = saved["cells"]
    cells: dict = {}
    missing: list[str] = []
    from_cache: list[str] = []
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for task_id in args.tasks:
            heavy = "Fetch" in task_id or "Hand" in task_id
            configs = [
                (p_g, args.learned_policy if policy == "blr" else policy)
                for p_g, policy in (CONFIGS[: args.robotics_configs] if heavy else CONFIGS)
            ]
            n_runs = args.robotics_runs if heavy else args.runs
            for p_g, policy in configs:
                key = f"{task_id}|{p_g}|{policy}"
                if key in cache and cache[key]["runs"] == n_runs:
                    cells[key] = cache[key]
                    from_cache.append(key)
                    continue
                if args.cached_only:
                    missing.append(key)
                    continue
                t = time.perf_counter()
                planner = dataclasses.replace(
                    base, p_g=p_g, local_policy=policy, local_policy_kwargs=policy_kwargs if policy != "random" else {}
                )
                runs = list(pool.map(one_run, [task_id] * n_runs, [planner] * n_runs, range(n_runs)))
                cells[key] = {**summarise(runs), "per_run": runs}
                cache[key] = cells[key]
                write_json(partial, {"settings": settings, "cells": cache})
                c = cells[key]
                print(
                    f"{key:44s} success {c['success_rate']:.0%}  "
                    f"timesteps {_fmt(c['timesteps_mean'], c['timesteps_std'])}"
                    f"  length {_fmt(c['trajectory_length_mean'], c['trajectory_length_std'])}"
                    f"  ({time.perf_counter() - t:.0f} s)",
                    flush=True,
                )
    md = markdown(cells)
    if args.goal_at_rest:
        md = (
            f"Success only at rest in the goal set (every velocity within {args.goal_at_rest:g}); "
            "the paper's columns are for its goal set alone.\n\n" + md
        )
    if args.expand_batch > 1:
        md = (
            f"Batched expansion: {args.expand_batch} nodes per iteration (nodes added in an "
            "iteration are candidates from the next one on); the paper's columns are for one.\n\n" + md
        )
    if missing:
        md += "\n\nNot run: " + ", ".join(missing)
    write_text(RESULTS / f"{name}.md", md + "\n")
    # (the targets are the paper's goal set's: not set for a stricter success)
    goals = None if args.goal_at_rest else targets(cells, args.learned_policy)
    path = write_result(
        name,
        {
            "settings": settings,
            "cells": cells,
            "targets": goals,
            "cells_not_run": missing,
            "cells_computed_by": (
                "earlier `python benchmarks/table1.py --workers 2` runs with these settings (the cache)"
                if args.cached_only
                else "this command"
            ),
            "cells_from_cache": from_cache,
            "paper": {k: {f"{p}|{q}": v for (p, q), v in d.items()} for k, d in PAPER.items()},
        },
    )
    print(md)
    print(json.dumps(goals, indent=1))
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
