"""Scaling R3L exploration: batched expansion (B nodes per iteration) and parallel workers.

Four parts, each written to ``results/scaling.json`` with the command that measured it
(parts not rerun are kept):

* ``throughput``: exploration timesteps per second against B, for each task, next to
  the raw single-env simulator rate (``env.unwrapped.step``) and the restore-plus-step
  rate (the planner's pattern, ``env_throughput``'s limit) measured in the same run, in
  alternating windows (the machine's speed drifts). The targets: with B = 64 the
  planner outruns the single-env simulator limit; the wall time per exploration
  timestep is at most 2x the restore-plus-step time on the MuJoCo tasks
  (``per_timestep_over_step_restore``; ``explore_speed`` measures B = 1). Runs use a
  success criterion that never holds, so every configuration spends exactly the same
  number of timesteps.
  On a machine with a GPU the classic tasks also run their batched dynamics there.
* ``efficiency``: Table 1's measure (mean timesteps to the goal, learned pi_l,
  ``p_g`` 0.05, budget 50k) for B = 1, 4, 16 and 64 (``--efficiency-batches``), over
  ``--efficiency-seeds`` seeds, with the solution depth: a
  path of depth T needs at least T iterations, i.e. ``B * T`` timesteps, which is
  why large B costs samples on tasks with long solutions. ``--efficiency-goal-lookahead
  L`` runs it with ``goal_subspace`` and ``goal_lookahead=L`` (rows ``task|lookaheadL``).
* ``floor``: what the throughput target is up against on this machine: the exact
  batched posterior update of the local policy (``BLRLocalPolicy.update_batch``, one
  per iteration as the issue asks, 300 features) in microseconds per transition at each
  B, beside each task's raw single-env step. Their ratio bounds the planner's rate
  over the raw single-env rate from above, even if sampling, nearest-neighbour search,
  features and stepping cost nothing (fastest of 30 calls; one BLAS thread, as in the
  planner).
* ``workers``: demonstrations per minute and exploration timesteps per second for 1,
  2 (and more, where the machine has the cores) workers, per backend (``process``,
  ``ray``), start-up included.

    python benchmarks/scaling.py                      # everything (about 10 min, 2 cores)
    python benchmarks/scaling.py --parts throughput   # one part
    python benchmarks/scaling.py --quick              # fewer steps and seeds
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from typing import Any

import gymnasium as gym
import numpy as np
from _common import RESULTS, stamp, write_result
from env_throughput import raw_rate, step_restore_rate

import r3l_torchrl  # noqa: F401  (registers the tasks)
from r3l_torchrl.envs import get_task
from r3l_torchrl.planning import MinReturn, make_planner

CLASSIC = ["r3l/MountainCarSparse-v0", "r3l/PendulumSparse-v0", "r3l/AcrobotSparse-v0", "r3l/CartpoleSwingupSparse-v0"]
NEVER = MinReturn(math.inf, at_episode_end=False)


def _planner_rate(task_id: str, batch: int, steps: int, device: Any = None, seed: int = 0) -> float:
    p = make_planner(
        gym.make(task_id).unwrapped,
        get_task(task_id),
        seed=seed,
        success=NEVER,
        expand_batch=batch,
        expand_device=device,
    )
    p.start(seed=seed)
    p.run(min(steps // 10, 2000))  # warm up (a tree of some size, caches)
    t = time.perf_counter()
    done = p.run(steps)
    return done / (time.perf_counter() - t)


def throughput(tasks: list[str], batches: list[int], steps: int, windows: int) -> dict[str, Any]:
    import torch

    devices: list[Any] = [None] + (["cuda"] if torch.cuda.is_available() else [])
    out: dict[str, Any] = {}
    for task_id in tasks:
        classic = task_id in CLASSIC
        raw, restore, rates = [], [], {}
        for _ in range(windows):  # alternate: raw, restore+step, then every B, then again
            raw.append(raw_rate(task_id, steps))
            restore.append(step_restore_rate(task_id, steps))
            for dev in devices if classic else [None]:
                for b in batches:
                    key = f"B={b}" + ("" if dev is None else f"@{dev}")
                    rates.setdefault(key, []).append(_planner_rate(task_id, b, steps, dev))
        raw_rate_, restore_rate = float(np.median(raw)), float(np.median(restore))
        out[task_id] = {
            "raw_single_env_steps_per_s": round(raw_rate_),
            "step_restore_steps_per_s": round(restore_rate),
            "planner_steps_per_s": {k: round(float(np.median(v))) for k, v in rates.items()},
            "ratio_to_raw_single_env": {k: round(float(np.median(v)) / raw_rate_, 3) for k, v in rates.items()},
            "per_timestep_over_step_restore": {
                k: round(restore_rate / float(np.median(v)), 3) for k, v in rates.items()
            },
        }
        print(task_id, json.dumps(out[task_id]), flush=True)
    return out


def floor(tasks: list[str], batches: list[int], repeats: int = 30) -> dict[str, Any]:
    from r3l_torchrl.modules.local_policy import BLRLocalPolicy
    from r3l_torchrl.utils import single_blas_thread

    rng = np.random.default_rng(0)
    update_us: dict[str, float] = {}
    with single_blas_thread():
        for b in batches:
            pi = BLRLocalPolicy(2, np.array([-1.0]), np.array([1.0]), seed=0)
            args = rng.uniform(-1, 1, (b, 2)), rng.uniform(-0.1, 0.1, (b, 2)), rng.uniform(-1, 1, (b, 1))
            for _ in range(3):  # past the first calls (allocation, the exact-statistics block)
                pi.update_batch(*args)
            best = math.inf
            for _ in range(repeats):
                t = time.perf_counter()
                pi.update_batch(*args)
                best = min(best, time.perf_counter() - t)
            update_us[f"B={b}"] = round(best / b * 1e6, 3)
    raw_us = {t: round(1e6 / max(raw_rate(t, 20_000) for _ in range(5)), 3) for t in tasks}
    out = {
        "blr_update_us_per_transition": update_us,
        "raw_single_env_step_us": raw_us,
        "max_ratio_to_raw_single_env": {
            t: {k: round(r / u, 3) for k, u in update_us.items()} for t, r in raw_us.items()
        },
    }
    print(json.dumps(out), flush=True)
    return out


def efficiency(tasks: list[str], batches: list[int], seeds: int, budget: int, lookahead: float = 0.0) -> dict[str, Any]:
    """Rows keyed by task; with ``lookahead`` (goal_subspace and goal_lookahead on),
    by ``task|lookaheadL``."""
    out: dict[str, Any] = {}
    options = {"goal_subspace": True, "goal_lookahead": lookahead} if lookahead else {}
    for task_id in tasks:
        row: dict[str, Any] = {}
        for b in batches:
            ts, depth, solved = [], [], 0
            for seed in range(seeds):
                p = make_planner(gym.make(task_id).unwrapped, get_task(task_id), seed=seed, expand_batch=b, **options)
                p.start(seed=seed)
                res = p.solve(budget)
                solved += res.solved
                ts.append(res.timesteps)
                depth.append(res.trajectory_length if res.solved else np.nan)
            row[f"B={b}"] = {
                "solved": f"{solved}/{seeds}",
                "mean_timesteps": round(float(np.mean(ts)), 1),
                "mean_depth": round(float(np.nanmean(depth)), 1) if solved else None,
                "B_times_depth": round(b * float(np.nanmean(depth)), 1) if solved else None,
            }
        base = row["B=1"]["mean_timesteps"]
        for b in batches:
            row[f"B={b}"]["ratio_to_B1"] = round(row[f"B={b}"]["mean_timesteps"] / base, 3)
        row["within_10pct_up_to_B16"] = all(row[f"B={b}"]["ratio_to_B1"] <= 1.1 for b in batches if b <= 16)
        key = f"{task_id}|lookahead{lookahead:g}" if lookahead else task_id
        out[key] = row
        print(key, json.dumps(row), flush=True)
    return out


def workers(task_id: str, counts: list[int], backends: list[str], n_demos: int, budget: int) -> dict[str, Any]:
    from r3l_torchrl.collectors import collect_demonstrations

    out: dict[str, Any] = {}
    if "ray" in backends:
        os.environ.setdefault("RAY_AUTH_MODE", "disabled")  # read when ray is imported (Ray 2.61)
        import ray

        ray.init(num_cpus=max(counts), include_dashboard=False, log_to_driver=False)
    for backend in backends:
        for w in counts:
            if w == 1 and backend != backends[0]:
                continue  # one worker runs in this process, whatever the backend
            t = time.perf_counter()
            res = collect_demonstrations(
                task_id, n_demos=n_demos, max_runs=2 * n_demos, num_workers=w, backend=backend, budget=budget
            )
            wall = time.perf_counter() - t
            key = "serial" if w == 1 else f"{backend} x{w}"
            busy = sum(r.wall_seconds for r in res.runs)  # time inside runs, start-up excluded
            out[key] = {
                "wall_seconds": round(wall, 2),
                "demos": len(res.demonstrations),
                "runs": len(res.runs),
                "timesteps": res.timesteps,
                "demos_per_minute": round(60 * len(res.demonstrations) / wall, 2),
                "timesteps_per_s": round(res.timesteps / wall),
                "per_worker_timesteps_per_s_in_runs": round(sum(r.timesteps for r in res.runs) / busy),
            }
            print(key, json.dumps(out[key]), flush=True)
    serial = out["serial"]["demos_per_minute"]
    for _k, v in out.items():
        v["speedup_demos_per_minute"] = round(v["demos_per_minute"] / serial, 2)
    if "ray" in backends:
        import ray

        ray.shutdown()
    return {"task": task_id, "n_demos": n_demos, "budget": budget, "cores": os.cpu_count(), **out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--parts",
        nargs="+",
        default=["throughput", "floor", "efficiency", "workers"],
        choices=["throughput", "floor", "efficiency", "workers"],
    )
    ap.add_argument("--tasks", nargs="+", default=CLASSIC + ["r3l/ReacherSparse-v0"])
    ap.add_argument("--batches", nargs="+", type=int, default=[1, 4, 16, 64, 256])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--efficiency-seeds",
        type=int,
        default=10,
        help="seeded runs per task and B in the efficiency part (4 with --quick)",
    )
    ap.add_argument(
        "--efficiency-batches",
        nargs="+",
        type=int,
        default=None,
        help="B values of the efficiency part (default: those of --batches up to 64, and 1)",
    )
    ap.add_argument(
        "--efficiency-goal-lookahead",
        type=float,
        default=0.0,
        help="efficiency part with goal_subspace and this goal_lookahead (rows "
        "keyed task|lookaheadL; 0: the paper's planner)",
    )
    ap.add_argument("--workers-task", default="r3l/AcrobotSparse-v0")
    ap.add_argument("--backends", nargs="+", default=["process", "ray"], choices=["process", "ray"])
    args = ap.parse_args()
    steps = 4000 if args.quick else 20000
    path = RESULTS / "scaling.json"
    figures: dict[str, Any] = {}
    if path.exists():
        old = json.loads(path.read_text())
        figures = {k: old[k] for k in ("throughput", "floor", "efficiency", "workers") if k in old}
    now = stamp()

    def save() -> None:  # after every part: an interrupted run keeps the parts it finished
        write_result("scaling", figures)

    def merged(part: str, new: dict[str, Any]) -> dict[str, Any]:
        """``new`` rows over the stored part's: tasks not rerun keep their rows, each row
        stamped with the command and date that measured it."""
        old = figures.get(part, {})
        old_stamp = {k: old[k] for k in ("command", "date") if k in old}
        rows = {k: {**old_stamp, **v} for k, v in old.items() if k.startswith("r3l/")}
        rows.update({k: {**now, **v} for k, v in new.items() if k.startswith("r3l/")})
        return {**now, **rows}

    if "throughput" in args.parts:
        figures["throughput"] = merged(
            "throughput", throughput(args.tasks, args.batches, steps, 1 if args.quick else 3)
        )
        save()
    if "floor" in args.parts:
        figures["floor"] = {**now, **floor(args.tasks, [b for b in args.batches if b > 1])}
        save()
    if "efficiency" in args.parts:
        eff_batches = sorted({1, *(args.efficiency_batches or [b for b in args.batches if b <= 64])})
        figures["efficiency"] = merged(
            "efficiency",
            efficiency(
                args.tasks,
                eff_batches,
                4 if args.quick else args.efficiency_seeds,
                50_000,
                args.efficiency_goal_lookahead,
            ),
        )
        save()
    if "workers" in args.parts:
        cores = os.cpu_count() or 1
        counts = sorted({1, 2, *([4] if cores >= 4 else []), *([cores] if cores >= 8 else [])})
        figures["workers"] = {
            **now,
            **workers(args.workers_task, counts, args.backends, 4 if args.quick else 16, 50_000),
        }
        save()
    print(RESULTS / "scaling.json")


if __name__ == "__main__":
    main()
