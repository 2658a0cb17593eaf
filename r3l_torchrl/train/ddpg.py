"""DDPG refinement (TorchRL's ``DDPGLoss`` and ``SoftUpdate``), the demonstrations in its buffer."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from r3l_torchrl.modules.actor import deterministic_actor, make_critic
from r3l_torchrl.objectives import demo_bc_loss
from r3l_torchrl.train.checkpoint import BufferState
from r3l_torchrl.train.run import Run

__all__ = ["ddpg_update", "refine_ddpg"]


def ddpg_update(loss: Any, batch: TensorDict, opt_actor: torch.optim.Optimizer,
                opt_critic: torch.optim.Optimizer, target_update: Any, *,
                demos: TensorDict | None = None, bc_weight: float = 0.0,
                q_filter: bool = True) -> dict[str, float]:
    """One DDPG step: critic and actor gradients from ``DDPGLoss``, then the soft target update.

    With ``demos`` and ``bc_weight > 0``, the actor's loss gains ``bc_weight`` times the
    behaviour-cloning term on those demonstration steps
    (:func:`~r3l_torchrl.objectives.demo_bc_loss`, Q-filtered unless ``q_filter`` is off).
    """
    out = loss(batch)
    total = out["loss_value"] + out["loss_actor"]
    logs = {}
    if demos is not None and bc_weight > 0:
        bc = demo_bc_loss(loss, demos, q_filter=q_filter)
        total = total + bc_weight * bc["loss_bc"]
        logs = {"loss_bc": float(bc["loss_bc"].detach()), "bc_kept": float(bc["bc_kept"])}
    opt_critic.zero_grad()
    opt_actor.zero_grad()
    total.backward()
    opt_critic.step()
    opt_actor.step()
    target_update.step()
    return {"loss_actor": float(out["loss_actor"].detach()), "loss_value": float(out["loss_value"].detach()),
            **logs}


_TRANSITION_KEYS = ("observation", "action", ("next", "observation"), ("next", "reward"),
                    ("next", "done"), ("next", "terminated"))


def refine_ddpg(run: Run) -> None:
    """DDPG with the demonstrations in its replay buffer; noise decays 0.3 -> 0.05."""
    cfg, task, env, actor, state = run.cfg, run.task, run.env, run.actor, run.state
    tracker, checkpoint, demos, bar = run.tracker, run.checkpoint, run.demos, run.bar
    policy = deterministic_actor(actor)
    critic = make_critic(task, env.action_spec.shape[-1], hidden=cfg.hidden_sizes)
    loss = DDPGLoss(policy, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.discount)
    target_update = SoftUpdate(loss, tau=cfg.ddpg_tau)
    opt_actor = torch.optim.Adam(list(loss.actor_network_params.values(True, True)), lr=cfg.ddpg_actor_lr)
    opt_critic = torch.optim.Adam(list(loss.value_network_params.values(True, True)), lr=cfg.ddpg_critic_lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.ddpg_buffer_size),
                                    batch_size=cfg.ddpg_batch_size)
    objects = {"actor": actor, "loss": loss, "opt_actor": opt_actor, "opt_critic": opt_critic,
               "buffer": BufferState(buffer)}
    if "buffer" not in checkpoint.restore(objects) and demos is not None and len(demos):
        buffer.extend(demos[:].select(*_TRANSITION_KEYS))  # demonstrations mixed in
    low, high = env.action_spec.space.low, env.action_spec.space.high
    half_range = (high - low) / 2
    if state.rl_start is None:
        state.rl_start = state.timestep  # the noise decays from here
    start = state.rl_start
    n = cfg.num_envs
    per_iteration = n * task.horizon
    # An iteration is a block of num_envs x horizon timesteps of the whole axis. A fresh
    # R3L run starts in the block of its exploration offset: without this the counter
    # caught up one vectorised step at a time, evaluating at every eval_every-th of them.
    state.iteration = max(state.iteration, state.timestep // per_iteration)
    # A resumed run goes on with its episodes (the env's states came with the checkpoint).
    td, state.rl_episodes = state.rl_episodes, None
    if td is None or getattr(env, "sim_state_dict", None) is None:
        td = env.reset()
    with_bc = cfg.ddpg_bc_weight > 0 and demos is not None and len(demos) > 0
    losses = {"loss_actor": 0.0, "loss_value": 0.0, **({"loss_bc": 0.0, "bc_kept": 0.0} if with_bc else {})}

    def save() -> None:
        state.rl_episodes = td
        checkpoint.save(objects, state)
        state.rl_episodes = None

    while state.timestep + n <= cfg.total_timesteps:
        frac = (state.timestep - start) / max(1, cfg.total_timesteps - start)
        sigma = cfg.noise_start + (cfg.noise_end - cfg.noise_start) * frac
        with torch.no_grad():
            td = policy(td)
            noisy = td["action"] + sigma * half_range * torch.randn_like(td["action"])
            td["action"] = torch.maximum(torch.minimum(noisy, high), low)
        td, next_root = env.step_and_maybe_reset(td)
        buffer.extend(td.select(*_TRANSITION_KEYS).clone())
        td = next_root
        state.timestep += n
        bar.update(n)
        if len(buffer) >= cfg.ddpg_warmup:
            for _ in range(cfg.ddpg_updates_per_step):
                bc = demos.sample(cfg.ddpg_batch_size) if with_bc else None
                losses = ddpg_update(loss, buffer.sample(), opt_actor, opt_critic, target_update,
                                     demos=bc, bc_weight=cfg.ddpg_bc_weight, q_filter=cfg.ddpg_q_filter)
        if state.timestep // per_iteration > state.iteration:
            state.iteration += 1
            tracker.log({**{f"train/{k}": v for k, v in losses.items()},
                         "train/noise_std": sigma, "train/buffer": len(buffer)}, state.timestep)
            run.maybe_evaluate(save)
