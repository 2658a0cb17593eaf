"""RL collection speed: what ``r3l train`` collects with, against references measured beside it.

Collection is TRPO's: a TorchRL ``Collector`` over ``make_rl_env(task, num_envs)``
(``r3l_torchrl.train.collection.rl_collector``, batches of ``num_envs x horizon`` new
episodes) with the Gaussian MLP actor's rollout path (``GaussianRolloutActor``) and the
task's TRPO ``num_envs`` (``configs/<task>-trpo.toml``, else 20), as training does.
Classic-control tasks: against TorchRL's single ``GymEnv`` with the same actor (target
at least 10x). MuJoCo tasks: against the raw single-env simulator rate
(``env.unwrapped.step``, no policy; target at least 0.5). Beside it, in the same
windows: ``env_rollout`` (the same env's ``rollout``, how training collected before it
used the Collector) and DDPG's collection (one vectorised step a batch, the noisy
deterministic actor) against the same steps in a hand loop of ``step_and_maybe_reset``.
Each is measured in alternating windows and the fastest window of each is compared
(the medians are recorded beside); tasks not rerun keep their rows. ``--num-envs N``
other than the task's config writes the row ``<task>|num_envs=N``.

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
from r3l_torchrl.modules.actor import GaussianRolloutActor, deterministic_actor, make_actor
from r3l_torchrl.train.collection import rl_collector
from r3l_torchrl.train.ddpg import TRANSITION_KEYS, NoisyRolloutActor

MUJOCO_TASKS = ("r3l/ReacherSparse-v0", "r3l/FetchReachSparse-v0", "r3l/HandReachSparse-v0")


def collector_rate(collector, repeats: int, keys: tuple | None = None) -> float:
    """Steps per second of ``repeats`` batches (with ``keys``: each batch's transitions taken, as DDPG does)."""
    batches = iter(collector)
    next(batches)  # warm-up
    t = time.perf_counter()
    n = 0
    for _ in range(repeats):
        batch = next(batches)
        if keys is not None:
            batch.select(*keys)[:, 0]
        n += batch.numel()
    return n / (time.perf_counter() - t)


def step_loop_rate(env, actor, sigma: float, steps: int) -> float:
    """DDPG's collection before the Collector: ``step_and_maybe_reset`` in a loop, the noise added by hand."""
    policy = deterministic_actor(actor)
    low, high = env.action_spec.space.low, env.action_spec.space.high
    td = env.reset()
    t = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            td = policy(td)
            noisy = td["action"] + sigma * (high - low) / 2 * torch.randn_like(td["action"])
            td["action"] = torch.maximum(torch.minimum(noisy, high), low)
            td, root = env.step_and_maybe_reset(td)
            td.select(*TRANSITION_KEYS).clone()
            td = root
    return steps * env.batch_size[0] / (time.perf_counter() - t)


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
    parser.add_argument(
        "--num-envs", type=int, default=None, help="rows of the RL env (default: the task's TRPO config, else 20)"
    )
    parser.add_argument("--tasks", nargs="*", default=[*BATCHED_TASKS, *MUJOCO_TASKS])
    parser.add_argument("--windows", type=int, default=3, help="alternating reference/collection windows")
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
        actor = make_actor(task, env.action_spec.shape[-1])
        policy = GaussianRolloutActor(actor)
        space = env.action_spec.space
        noisy = NoisyRolloutActor(actor, space.low, space.high)
        noisy.sigma = 0.3
        trpo = rl_collector(env, policy, frames_per_batch=num_envs * task.horizon, reset_at_each_iter=True)
        ddpg_steps = max(task.horizon, 200)
        name = "torchrl_gymenv" if task_id in BATCHED_TASKS else "raw_single_env"
        single = GymEnv(task_id) if task_id in BATCHED_TASKS else None
        windows: dict[str, list[float]] = {
            name: [],
            "collection": [],
            "env_rollout": [],
            "ddpg_collection": [],
            "ddpg_step_loop": [],
        }
        for _ in range(args.windows):  # alternate: the machine's speed drifts
            windows[name].append(
                rate(single, policy, task.horizon, 2) if single is not None else raw_rate(task_id, 2000)
            )
            windows["collection"].append(collector_rate(trpo, 2))
            windows["env_rollout"].append(rate(env, policy, task.horizon, 2))
            ddpg = rl_collector(env, noisy, frames_per_batch=num_envs, reset_at_each_iter=False)
            windows["ddpg_collection"].append(collector_rate(ddpg, ddpg_steps, TRANSITION_KEYS))
            ddpg.shutdown(close_env=False)
            windows["ddpg_step_loop"].append(step_loop_rate(env, actor, noisy.sigma, ddpg_steps))
        trpo.shutdown(close_env=False)
        # The fastest window of each: interference on this VM only slows a window down
        # (timeit's argument for the minimum time); the medians are kept beside.
        best = {k: max(v) for k, v in windows.items()}
        median = {k: float(np.median(v)) for k, v in windows.items()}
        rows[key] = {
            **stamp(),
            "num_envs": num_envs,
            "windows": args.windows,
            **{f"{k}_steps_per_s": round(v, 1) for k, v in best.items()},
            f"ratio_over_{name}": round(best["collection"] / best[name], 3),
            "ratio_over_env_rollout": round(best["collection"] / best["env_rollout"], 3),
            "ddpg_ratio_over_step_loop": round(best["ddpg_collection"] / best["ddpg_step_loop"], 3),
            **{f"median_{k}_steps_per_s": round(v, 1) for k, v in median.items()},
            "ratio_of_medians": round(median["collection"] / median[name], 3),
        }
        print(
            f"{task_id:32s} {name} {best[name]:8.0f}/s  collection({num_envs}) {best['collection']:9.0f}/s "
            f"x{best['collection'] / best[name]:.2f}; env.rollout {best['env_rollout']:9.0f}/s; "
            f"DDPG collector {best['ddpg_collection']:8.0f}/s, step loop {best['ddpg_step_loop']:8.0f}/s"
        )
    print(f"wrote {write_result('rl_collection', {'tasks': rows})}")


if __name__ == "__main__":
    main()
