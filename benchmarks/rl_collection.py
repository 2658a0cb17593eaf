"""RL collection speed: what ``r3l train`` collects with, against two references.

Collection is ``make_rl_env(task, num_envs).rollout(horizon, actor)`` with the Gaussian
MLP actor's rollout path (``GaussianRolloutActor``) and the task's TRPO ``num_envs``
(``configs/<task>-trpo.toml``, else 20), as training does. Classic-control tasks:
against TorchRL's single ``GymEnv`` with the same actor (target at least 10x). MuJoCo tasks: against the raw
single-env simulator rate (``env.unwrapped.step``, no policy; target at least 0.5).
Reference and collection are measured in alternating windows and the fastest window of
each is compared (the medians are recorded beside); tasks not rerun keep their rows.
``--num-envs N`` other than the task's config writes the row ``<task>|num_envs=N``.

    python benchmarks/rl_collection.py
    python benchmarks/rl_collection.py --tasks r3l/AcrobotSparse-v0 --num-envs 40
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib

import numpy as np
import torch
from _common import RESULTS, config_path, stamp, write_result
from env_throughput import raw_rate
from torchrl.envs import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

import r3l_torchrl  # noqa: F401
from r3l_torchrl.envs import get_task, make_rl_env
from r3l_torchrl.envs.batched import BATCHED_TASKS
from r3l_torchrl.modules.actor import GaussianRolloutActor, make_actor

MUJOCO_TASKS = ("r3l/ReacherSparse-v0", "r3l/FetchReachSparse-v0", "r3l/HandReachSparse-v0")


def rate(env, actor, steps: int, repeats: int) -> float:
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        env.rollout(5, actor, break_when_any_done=False)  # warm-up
        t = time.perf_counter()
        n = 0
        for _ in range(repeats):
            td = env.rollout(steps, actor, break_when_any_done=False)
            n += td.numel()
    return n / (time.perf_counter() - t)


def _config_num_envs(task_id: str) -> int:
    config = config_path(task_id, "trpo")
    return tomllib.loads(config.read_text()).get("num_envs", 20) if config.exists() else 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=None,
                        help="rows of the RL env (default: the task's TRPO config, else 20)")
    parser.add_argument("--tasks", nargs="*", default=[*BATCHED_TASKS, *MUJOCO_TASKS])
    parser.add_argument("--windows", type=int, default=3,
                        help="alternating reference/collection windows")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = RESULTS / "rl_collection.json"
    rows = json.loads(path.read_text()).get("tasks", {}) if path.exists() else {}  # other tasks kept
    for task_id in args.tasks:
        task = get_task(task_id)
        configured = _config_num_envs(task_id)
        num_envs = args.num_envs or configured
        # the config's num_envs is the task's row; another num_envs gets a row of its own
        key = task_id if num_envs == configured else f"{task_id}|num_envs={num_envs}"
        env = make_rl_env(task_id, num_envs, seed=0)
        actor = GaussianRolloutActor(make_actor(task, env.action_spec.shape[-1]))
        name = "torchrl_gymenv" if task_id in BATCHED_TASKS else "raw_single_env"
        single = GymEnv(task_id) if task_id in BATCHED_TASKS else None
        refs, collected = [], []
        for _ in range(args.windows):  # alternate: the machine's speed drifts
            refs.append(rate(single, actor, task.horizon, 2) if single is not None
                        else raw_rate(task_id, 2000))
            collected.append(rate(env, actor, task.horizon, 2))
        # The fastest window of each: interference on this VM only slows a window down
        # (timeit's argument for the minimum time); the medians are kept beside.
        reference, rate_ = max(refs), max(collected)
        rows[key] = {**stamp(), f"{name}_steps_per_s": round(reference, 1),
                         "collection_steps_per_s": round(rate_, 1), "num_envs": num_envs,
                         f"ratio_over_{name}": round(rate_ / reference, 3), "windows": args.windows,
                         f"median_{name}_steps_per_s": round(float(np.median(refs)), 1),
                         "median_collection_steps_per_s": round(float(np.median(collected)), 1),
                         "ratio_of_medians": round(float(np.median(collected) / np.median(refs)), 3)}
        print(f"{task_id:32s} {name} {reference:8.0f}/s  collection({num_envs}) {rate_:9.0f}/s  "
              f"x{rate_ / reference:.2f} (medians x{np.median(collected) / np.median(refs):.2f}; "
              f"windows {[round(r) for r in refs]} / {[round(c) for c in collected]})")
    print(f"wrote {write_result('rl_collection', {'tasks': rows})}")


if __name__ == "__main__":
    main()
