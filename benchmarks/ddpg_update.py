"""DDPG's update step with the fused soft target update, against TorchRL's ``SoftUpdate`` beside it.

One update is what ``refine_ddpg`` does per update: a replay batch sampled from a
TorchRL buffer, ``ddpg_update`` (``DDPGLoss``, the backward pass, both Adam steps) and
the target update, on a DDPG config's networks and batch size. The two target updaters
(``r3l_torchrl.objectives.FusedSoftUpdate`` and TorchRL's ``SoftUpdate``) are timed in
alternating windows on twin losses with the same weights; the fastest window of each is
compared (the medians are recorded beside), and the twins' target networks are checked
bitwise equal at the end. The target update alone is timed the same way. Each config
is a row of ``results/ddpg_update.json``; configs not rerun keep theirs.

    python benchmarks/ddpg_update.py
    python benchmarks/ddpg_update.py --config configs/ablations/cartpoleswingup-ddpg-sb3.toml
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
from _common import RESULTS, stamp, write_result
from tensordict import TensorDict
from torchrl.data import Bounded, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

import r3l_torchrl  # noqa: F401
from r3l_torchrl.config import load_settings
from r3l_torchrl.envs import make_rl_env
from r3l_torchrl.modules.actor import make_actor
from r3l_torchrl.objectives import FusedSoftUpdate
from r3l_torchrl.train import TrainConfig, ddpg_update
from r3l_torchrl.train.ddpg import ddpg_learner

ROOT = Path(__file__).resolve().parents[1]


def twin(cfg: TrainConfig, spec: Bounded, updater: type[SoftUpdate]) -> tuple:
    """A DDPG loss, its optimisers and target updater (``refine_ddpg``'s), on weights seeded alike."""
    torch.manual_seed(0)
    bounds = (spec.space.low[0], spec.space.high[0])
    actor = make_actor(
        cfg.task_spec, spec.shape[-1], hidden=cfg.hidden_sizes, activation=cfg.activation, action_bounds=bounds
    )
    return ddpg_learner(actor, spec.shape[-1], cfg, updater)


def replay(cfg: TrainConfig, action_dim: int, n: int) -> TensorDictReplayBuffer:
    """A buffer of ``n`` random transitions in the task's bounds, sampling ``ddpg_batch_size``."""
    task = cfg.task_spec
    low, high = torch.as_tensor(task.state_low), torch.as_tensor(task.state_high)
    obs = low + (high - low) * torch.rand(n, task.state_dim)
    transitions = TensorDict(
        {
            "observation": obs.float(),
            "action": torch.rand(n, action_dim) * 2 - 1,
            "next": {
                "observation": obs.float(),
                "reward": -torch.ones(n, 1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(n), batch_size=cfg.ddpg_batch_size)
    buffer.extend(transitions)
    return buffer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", default="configs/mountaincar-ddpg.toml", help="a DDPG config (its networks, batch, tau)"
    )
    parser.add_argument("--updates", type=int, default=500, help="updates a window")
    parser.add_argument("--windows", type=int, default=5, help="alternating windows of each")
    args = parser.parse_args()
    torch.set_num_threads(1)
    path = ROOT / args.config
    if not path.is_file():
        raise SystemExit(f"--config {args.config}: no such file under {ROOT}")
    cfg = TrainConfig.from_dict(load_settings(path))
    if cfg.algo != "ddpg":
        raise SystemExit(f"--config {args.config}: algo is {cfg.algo!r}, not 'ddpg'")
    spec = make_rl_env(cfg.env_name, 1, 0).action_spec
    buffer = replay(cfg, spec.shape[-1], 10_000)
    twins = {"torchrl_soft_update": twin(cfg, spec, SoftUpdate), "fused_soft_update": twin(cfg, spec, FusedSoftUpdate)}
    update_s: dict[str, list[float]] = {k: [] for k in twins}
    target_s: dict[str, list[float]] = {k: [] for k in twins}
    for _ in range(args.windows):  # alternate: the machine's speed drifts
        for name, (loss, opt_a, opt_c, updater) in twins.items():
            torch.manual_seed(1)  # the same batches for both twins
            t = time.perf_counter()
            for _ in range(args.updates):
                ddpg_update(loss, buffer.sample(), opt_a, opt_c, updater)
            update_s[name].append((time.perf_counter() - t) / args.updates)
            t = time.perf_counter()
            for _ in range(args.updates):
                updater.step()
            target_s[name].append((time.perf_counter() - t) / args.updates)
    fused, ref = twins["fused_soft_update"][0], twins["torchrl_soft_update"][0]
    same = all(
        torch.equal(fused.state_dict()[k], v) for k, v in ref.state_dict().items() if isinstance(v, torch.Tensor)
    )
    if not same:
        raise SystemExit("the fused soft update's networks differ from TorchRL's: not written")
    best = {k: min(v) for k, v in update_s.items()}
    best_target = {k: min(v) for k, v in target_s.items()}
    row = {
        **stamp(),
        "hidden_sizes": list(cfg.hidden_sizes),
        "batch_size": cfg.ddpg_batch_size,
        "updates_per_window": args.updates,
        "windows": args.windows,
        "load_average_1min": round(os.getloadavg()[0], 2),
        **{f"{k}_update_us": round(v * 1e6, 1) for k, v in best.items()},
        **{f"{k}_target_step_us": round(v * 1e6, 1) for k, v in best_target.items()},
        "update_speedup": round(best["torchrl_soft_update"] / best["fused_soft_update"], 3),
        "target_step_speedup": round(best_target["torchrl_soft_update"] / best_target["fused_soft_update"], 3),
        **{f"median_{k}_update_us": round(float(np.median(v)) * 1e6, 1) for k, v in update_s.items()},
        "bitwise_equal": same,
    }
    print(
        f"{args.config}: update {row['torchrl_soft_update_update_us']:.0f} us (TorchRL's SoftUpdate) -> "
        f"{row['fused_soft_update_update_us']:.0f} us (fused), x{row['update_speedup']:.2f}; target step "
        f"{row['torchrl_soft_update_target_step_us']:.0f} -> {row['fused_soft_update_target_step_us']:.0f} us"
    )
    path = RESULTS / "ddpg_update.json"
    rows = json.loads(path.read_text()).get("configs", {}) if path.exists() else {}  # other configs kept
    rows[args.config] = row
    print(f"wrote {write_result('ddpg_update', {'configs': rows})}")


if __name__ == "__main__":
    main()
