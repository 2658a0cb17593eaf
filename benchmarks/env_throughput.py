"""The physical limit: steps per second of each task's simulator.

For every task, in one run (so the figures share the machine's state):

* ``raw``: the gymnasium env's own ``step`` (``env.unwrapped.step``);
* ``step_restore``: ``restore_snapshot`` then ``step`` from a stored node, the
  planner's inner pattern; every later exploration speed is a ratio against it;
* ``torchrl``: a TorchRL ``step`` through ``make_env`` (tensordicts, specs, snapshot).

    python benchmarks/env_throughput.py            # all tasks
    python benchmarks/env_throughput.py --quick    # fewer steps
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from _common import write_result
from torchrl.envs.utils import step_mdp

import r3l_torchrl
from r3l_torchrl.envs import make_env

STEPS = {"classic": 20000, "Reacher": 10000, "Fetch": 2000, "Hand": 2000}


def _n_steps(task_id: str, scale: float) -> int:
    for key, n in STEPS.items():
        if key in task_id:
            return max(200, int(n * scale))
    return max(200, int(STEPS["classic"] * scale))


def raw_rate(task_id: str, n: int) -> float:
    env = gym.make(task_id).unwrapped
    env.reset(seed=0)
    acts = (
        np.random.default_rng(0)
        .uniform(env.action_space.low, env.action_space.high, size=(n, *env.action_space.shape))
        .astype(np.float32)
    )
    t = time.perf_counter()
    for a in acts:
        if env.step(a)[2] or env.elapsed_steps >= env.task.horizon:
            env.reset()
    return n / (time.perf_counter() - t)


def step_restore_rate(task_id: str, n: int) -> float:
    env = gym.make(task_id).unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    snaps = []
    for _ in range(64):
        env.step(rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32))
        snaps.append(env.save_snapshot())
        if env.elapsed_steps >= env.task.horizon - 1:
            env.reset()
    acts = rng.uniform(env.action_space.low, env.action_space.high, size=(n, *env.action_space.shape)).astype(
        np.float32
    )
    idx = rng.integers(0, len(snaps), size=n)
    t = time.perf_counter()
    for i, a in zip(idx, acts):
        env.restore_snapshot(snaps[i])
        env.step(a)
    return n / (time.perf_counter() - t)


def torchrl_rate(task_id: str, n: int) -> float:
    env = make_env(task_id)
    env.set_seed(0)
    td = env.reset()
    acts = [env.action_spec.rand() for _ in range(n)]
    t = time.perf_counter()
    for a in acts:
        td["action"] = a
        td = env.step(td)
        done = bool(td["next", "done"])
        td = step_mdp(td)
        if done:
            td = env.reset()
    return n / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(r3l_torchrl.TASK_IDS))
    parser.add_argument("--quick", action="store_true", help="a tenth of the steps")
    args = parser.parse_args()
    torch.set_num_threads(1)
    scale = 0.1 if args.quick else 1.0
    rows = {}
    for task_id in args.tasks:
        n = _n_steps(task_id, scale)
        raw = raw_rate(task_id, n)
        sr = step_restore_rate(task_id, n)
        trl = torchrl_rate(task_id, max(200, n // 4))
        rows[task_id] = {
            "steps": n,
            "raw_steps_per_s": round(raw, 1),
            "step_restore_per_s": round(sr, 1),
            "torchrl_steps_per_s": round(trl, 1),
            "step_restore_over_raw": round(sr / raw, 3),
            "torchrl_over_raw": round(trl / raw, 3),
            "raw_step_us": round(1e6 / raw, 2),
            "step_restore_us": round(1e6 / sr, 2),
        }
        print(f"{task_id:32s} raw {raw:9.0f}/s  step+restore {sr:9.0f}/s  torchrl {trl:7.0f}/s")
    path = write_result("env_throughput", {"tasks": rows, "quick": args.quick})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
