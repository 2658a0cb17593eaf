"""Hindsight demonstrations on Reacher: what relabelled tree paths do for behaviour cloning.

For each seed s, one exploration as ``r3l train --explore-seed-stride 1`` makes it
(runs seeded s, s + 1, ...; 10 demonstrations, budget 50k, ``p_g`` 0.05) with
``hindsight=H``, then behaviour cloning of the Reacher policy (4 x 128 relu) on the
planner's own demonstrations only, and on those plus the relabelled ones, each with a
few step counts; each policy's deterministic goal success over 100 evaluation episodes
(the same start states for every variant of a seed).
Seeds are cached as they finish (``hindsight.partial.json``), so an interrupted run
resumes.

    python benchmarks/hindsight.py --seeds 10
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from _common import RESULTS, write_json, write_result

TASK = "r3l/ReacherSparse-v0"


def one_seed(seed: int, hindsight: int, bc_steps: list[int], episodes: int) -> dict:
    import torch
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from r3l_torchrl.collectors import collect_demonstrations
    from r3l_torchrl.envs import get_task
    from r3l_torchrl.modules.actor import make_actor
    from r3l_torchrl.pretrain import pretrain_bc
    from r3l_torchrl.train import evaluate

    task = get_task(TASK)
    torch.set_num_threads(1)
    found = collect_demonstrations(
        TASK, n_demos=10, seed=seed, budget=50_000, p_g=0.05, frames_per_batch=2000, hindsight=hindsight
    )
    sets = {"plain": found.demonstrations, f"hindsight{hindsight}": found.demonstrations + found.hindsight}
    row = {
        "seed": seed,
        "explore_timesteps": found.timesteps,
        "plain_demos": len(found.demonstrations),
        "hindsight_demos": len(found.hindsight),
        "cells": {},
    }
    for name, demos in sets.items():
        data = torch.cat([d.select("observation", "action") for d in demos])
        for steps in bc_steps:
            torch.manual_seed(seed)
            actor = make_actor(task, 2, init_std=0.3)
            buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(len(data)), batch_size=256)
            buffer.extend(data)
            loss = pretrain_bc(actor, buffer, steps=steps, lr=1e-3)[-1][1]
            ev = evaluate(actor, TASK, episodes, seed + 10_000)
            row["cells"][f"{name}-bc{steps}"] = {
                "transitions": len(data),
                "bc_loss": loss,
                "success_rate": ev["success_rate"],
                "return": ev["return"],
            }
            print(
                f"seed {seed} {name} bc {steps}: success {ev['success_rate']:.2f}, "
                f"return {ev['return']:.1f} ({len(data)} transitions)",
                flush=True,
            )
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--hindsight", type=int, default=100, help="relabelled demonstrations per run")
    parser.add_argument("--bc-steps", type=int, nargs="+", default=[1000, 5000])
    parser.add_argument("--episodes", type=int, default=100, help="evaluation episodes per policy")
    args = parser.parse_args()
    if args.seeds < 1 or args.hindsight < 1 or args.episodes < 1 or min(args.bc_steps) < 1:
        parser.error("--seeds, --hindsight, --episodes and --bc-steps must be >= 1")
    settings = {"hindsight": args.hindsight, "bc_steps": args.bc_steps, "episodes": args.episodes}
    partial = RESULTS / "hindsight.partial.json"
    cache = {}
    if partial.exists():
        saved = json.loads(partial.read_text())
        cache = saved["seeds"] if saved.get("settings") == settings else {}
    for seed in range(args.seeds):
        if str(seed) not in cache:
            cache[str(seed)] = one_seed(seed, args.hindsight, args.bc_steps, args.episodes)
            write_json(partial, {"settings": settings, "seeds": cache})
    rows = [cache[str(s)] for s in range(args.seeds)]
    names = list(rows[0]["cells"])
    summary = {}
    for name in names:
        success = np.array([r["cells"][name]["success_rate"] for r in rows])
        returns = np.array([r["cells"][name]["return"] for r in rows])
        summary[name] = {
            "success_mean": float(success.mean()),
            "success_stderr": float(success.std(ddof=1) / np.sqrt(len(rows))) if len(rows) > 1 else None,
            "return_mean": float(returns.mean()),
        }
    base = summary[f"plain-bc{args.bc_steps[0]}"]["success_mean"]
    for name in names:  # against the planner's own demonstrations with the first --bc-steps (the config's 1000)
        summary[name]["success_ratio_to_plain"] = summary[name]["success_mean"] / base if base else None
        print(f"{name}: success {summary[name]['success_mean']:.3f}, return {summary[name]['return_mean']:.1f}")
    path = write_result("hindsight", {"task": TASK, "settings": settings, "seeds": rows, "summary": summary})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
