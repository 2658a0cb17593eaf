"""Time to result: wall-clock and timesteps until a preset reaches its target return, R3L beside its baseline.

Reads the per-seed runs of one ``learning_curves.py`` pair (its archive,
``results/learning_curves_runs.json``) and, for each run, finds where the deterministic
evaluation return first reaches the target (``first``) and where it reaches it for good,
at or above it at every later evaluation to the budget (``settled``: the policy the
run's ``policy.pt`` holds is that good from then on). Each is a ``[timestep, seconds]``
pair: the run's timestep axis (exploration's timesteps first) and its wall-clock seconds
from the start of ``r3l train`` (exploration, pretraining and earlier evaluations
included), as each summary's ``eval_wall_curve`` records them. Both sides' runs are the
pair's, made by one ``learning_curves.py`` invocation on this machine (its command, and
so its ``--workers``, is recorded with each entry), so their clocks are comparable.

A side's median counts a run that never reaches the target as infinitely late: it is
``null`` when fewer than half of the seeds reach it. The target defaults to the paper's
final R3L-TRPO median for the task; ``--target`` states another.

    python benchmarks/learning_curves.py --tasks r3l/MountainCarSparse-v0 --algos ddpg --budget 30000 \\
        --seeds 10 --r3l-config configs/mountaincar-ddpg.toml --base-config configs/mountaincar-ddpg.toml \\
        --label preset
    python benchmarks/time_to_result.py --task r3l/MountainCarSparse-v0 --algo ddpg --budget 30000 \\
        --seeds 10 --label preset --target -68

Every invocation adds (or replaces) its entry in ``results/time_to_result.json``, one per
pair and target (keyed ``<pair>@<target>``); the table in ``benchmarks/README.md`` is
generated from it (``report.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np
from _common import RESULTS, locked, stamp, write_result
from learning_curves import ARCHIVE, PAPER, STORED, archive_key, archived_runs, entry_key, run_dir

from r3l_torchrl.train.config import ALGOS

OUT = RESULTS / "time_to_result.json"


def first_at(curve: list, walls: list, target: float) -> list | None:
    """The first evaluation at or above ``target``: ``[timestep, seconds]``, or ``None``."""
    for (t, r), w in zip(curve, walls, strict=True):
        if r >= target:
            return [int(t), w]
    return None


def settled_at(curve: list, walls: list, target: float) -> list | None:
    """The evaluation from which every later one (the last included) is at or above
    ``target``: ``[timestep, seconds]``, or ``None`` when the last one is below it."""
    at = None
    for (t, r), w in zip(curve, walls, strict=True):
        if r < target:
            at = None
        elif at is None:
            at = [int(t), w]
    return at


def median_of(points: list[list | None], index: int) -> float | None:
    """The median of ``points``' ``index``-th values, a missing point counted as infinitely
    late; ``None`` when fewer than half of the points exist."""
    values = [math.inf if p is None or p[index] is None else float(p[index]) for p in points]
    median = float(np.median(values)) if values else math.inf
    return None if math.isinf(median) or math.isnan(median) else round(median, 2)


def side(summaries: list[dict], target: float) -> dict:
    """One side's per-seed points and medians. Runs made before runs recorded their
    wall-clock (no ``eval_wall_curve``) give their points' seconds as ``None``, and the
    side says so (``wall_clock``): its timesteps stand, its seconds are not known."""
    first, settled = [], []
    timed = all("eval_wall_curve" in s for s in summaries)
    for s in summaries:
        curve = s["eval_curve"]
        walls = [w for _, w in s["eval_wall_curve"]] if timed else [None] * len(curve)
        first.append(first_at(curve, walls, target))
        settled.append(settled_at(curve, walls, target))
    return {
        "seeds": len(summaries),
        "wall_clock": timed,
        "first": first,
        "settled": settled,
        "reached": sum(p is not None for p in first),
        "settled_count": sum(p is not None for p in settled),
        "first_median_timesteps": median_of(first, 0),
        "first_median_seconds": median_of(first, 1),
        "settled_median_timesteps": median_of(settled, 0),
        "settled_median_seconds": median_of(settled, 1),
        "run_median_seconds": round(float(np.median([s["wall_seconds"] for s in summaries])), 2),
        "final_returns": [round(s["final_eval_return"], 3) for s in summaries],
    }


def _ratio(base: float | None, ours: float | None) -> float | None:
    return round(base / ours, 3) if base is not None and ours is not None and ours > 0 else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--algo", required=True, choices=list(ALGOS))
    parser.add_argument("--budget", type=int, default=None, help="the pair's timesteps (default: the paper's)")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--label", default="", help="the pair's learning_curves.py --label")
    parser.add_argument("--base-label", default=None, help="the baseline's label, when it is another")
    parser.add_argument(
        "--target", type=float, default=None, help="the return to reach (default: the paper's final R3L-TRPO median)"
    )
    args = parser.parse_args()
    paper = PAPER.get(args.task)
    budget = args.budget or (paper or {}).get("budget")
    if budget is None:
        parser.error(f"--budget: the paper has no budget for {args.task}")
    target = args.target if args.target is not None else (paper or {}).get("r3l-trpo", [[None, None]])[-1][1]
    if target is None:
        parser.error(f"--target: the paper has no final R3L-TRPO median for {args.task}")
    runs = archived_runs()
    sides, missing = {}, []
    base_label = args.label if args.base_label is None else args.base_label
    for variant, label in (("r3l", args.label), ("base", base_label)):
        keys = [archive_key(run_dir(args.task, args.algo, variant, seed, budget, label)) for seed in range(args.seeds)]
        missing += [k for k in keys if k not in runs]
        sides[variant] = [runs[k] for k in keys if k in runs]
    if missing:
        sys.exit(
            f"time_to_result: {len(missing)} runs missing from {ARCHIVE.name}, first {missing[0]}: "
            "run learning_curves.py first"
        )
    r3l, base = side(sides["r3l"], target), side(sides["base"], target)
    if not r3l["wall_clock"]:
        sys.exit(
            "time_to_result: R3L's runs were made before runs recorded their wall-clock (eval_wall_curve): "
            "rerun them under a label of their own (learning_curves.py --label L --base-label B)"
        )
    pair_key = entry_key(args.task, args.algo, budget, args.label)  # the pair's learning_curves.json entry
    pair = json.loads(STORED.read_text())["runs"].get(pair_key, {}) if STORED.exists() else {}
    key = f"{pair_key}@{target:g}"  # one entry per pair and target
    entry = {
        **stamp(),
        "task": args.task,
        "algo": args.algo,
        "budget": budget,
        "label": args.label,
        "target": target,
        "target_source": "--target" if args.target is not None else "paper's final R3L-TRPO median",
        "runs_command": pair.get("command"),
        "r3l": r3l,
        "base": base,
        "base_over_r3l_settled_seconds": _ratio(base["settled_median_seconds"], r3l["settled_median_seconds"]),
        "base_over_r3l_settled_timesteps": _ratio(base["settled_median_timesteps"], r3l["settled_median_timesteps"]),
    }
    with locked(OUT):
        stored = json.loads(OUT.read_text())["entries"] if OUT.exists() else {}
        stored[key] = entry
        print(f"wrote {write_result('time_to_result', {'entries': stored})}")
    for what, s in (("R3L", r3l), ("baseline", base)):
        print(
            f"{what}: reached {s['reached']}/{s['seeds']}, settled {s['settled_count']}/{s['seeds']}, "
            f"median settled at {s['settled_median_timesteps']} timesteps, {s['settled_median_seconds']} s"
        )


if __name__ == "__main__":
    main()
