"""Measures the range each state dimension reaches, to set a task's sampling bounds.

Runs episodes from the task's start states under uniformly random actions and under
bang-bang actions (random sign held for a random number of steps, which reaches higher
speeds), and prints the min and max seen per dimension beside the task's bounds.

    python benchmarks/measure_bounds.py --task r3l/CartpoleSwingupSparse-v0 --episodes 200
"""

from __future__ import annotations

import argparse
import json

import gymnasium as gym
import numpy as np

import r3l_torchrl  # noqa: F401  (registers the tasks)
from r3l_torchrl.envs.tasks import get_task


def measure(task_id: str, episodes: int, seed: int) -> dict:
    env = gym.make(task_id).unwrapped
    rng = np.random.default_rng(seed)
    lo = np.full(env.task.state_dim, np.inf)
    hi = -lo
    space = env.action_space
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        bang = ep % 2 == 1
        a = space.sample()
        hold = 0
        done = False
        while not done:
            if not bang:
                a = rng.uniform(space.low, space.high)
            elif hold <= 0:
                a = np.where(rng.random(space.shape) < 0.5, space.low, space.high)
                hold = int(rng.integers(1, 30))
            hold -= 1
            obs, _, term, trunc, _ = env.step(a.astype(np.float32))
            lo, hi = np.minimum(lo, obs), np.maximum(hi, obs)
            done = term or trunc
    spec = get_task(task_id)
    return {
        "task": task_id,
        "episodes": episodes,
        "dims": [
            {"name": n, "seen": [float(a), float(b)], "bounds": [float(c), float(d)]}
            for n, a, b, c, d in zip(spec.state_names, lo, hi, spec.state_low, spec.state_high)
        ],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    out = measure(args.task, args.episodes, args.seed)
    for d in out["dims"]:
        flag = "" if d["bounds"][0] <= d["seen"][0] and d["seen"][1] <= d["bounds"][1] else "  <-- outside"
        print(
            f"{d['name']:>12} seen [{d['seen'][0]:9.4f}, {d['seen'][1]:9.4f}]"
            f"  bounds [{d['bounds'][0]:9.4f}, {d['bounds'][1]:9.4f}]{flag}"
        )
    print(json.dumps({"task": out["task"], "episodes": out["episodes"]}))


if __name__ == "__main__":
    main()
