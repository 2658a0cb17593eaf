"""RL collection speed: the batched classic-control env against TorchRL's single ``GymEnv``.

Both collect with the same actor (the Gaussian MLP of ``make_actor``), as training does:
``BatchedClassicEnv(num_envs).rollout(horizon, actor)`` against
``GymEnv(task).rollout(horizon, actor)``, in one run. Target: at least 10x.

    python benchmarks/rl_collection.py
"""

from __future__ import annotations

import argparse
import time

import torch
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

import r3l_torchrl  # noqa: F401
from r3l_torchrl.envs import get_task
from r3l_torchrl.envs.batched import BATCHED_TASKS, BatchedClassicEnv
from r3l_torchrl.modules.actor import make_actor

from _common import write_result


def rate(env, actor, steps: int, repeats: int) -> float:
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        env.rollout(5, actor, break_when_any_done=False)  # warm-up
        t = time.perf_counter()
        n = 0
        for _ in range(repeats):
            td = env.rollout(steps, actor, break_when_any_done=False)
            n += td.numel()
    return n / (time.perf_counter() - t)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=20)
    parser.add_argument("--tasks", nargs="*", default=list(BATCHED_TASKS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = {}
    for task_id in args.tasks:
        task = get_task(task_id)
        actor = make_actor(task, 1)
        single = rate(GymEnv(task_id), actor, task.horizon, 3)
        batched = rate(BatchedClassicEnv(task_id, args.num_envs, seed=0), actor, task.horizon, 3)
        rows[task_id] = {"gymenv_steps_per_s": round(single, 1), "batched_steps_per_s": round(batched, 1),
                         "num_envs": args.num_envs, "ratio": round(batched / single, 2)}
        print(f"{task_id:32s} GymEnv {single:8.0f}/s  batched({args.num_envs}) {batched:9.0f}/s  "
              f"x{batched / single:.1f}")
    print(f"wrote {write_result('rl_collection', {'tasks': rows})}")


if __name__ == "__main__":
    main()
