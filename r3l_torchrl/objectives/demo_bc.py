"""Demonstrations beside RL: a Q-filtered behaviour-cloning term for DDPG, DAPG's weight for TRPO.

Not the paper's DDPG (its R3L-DDPG uses the demonstrations only to pretrain the actor and
as replay data). ``Overcoming Exploration in Reinforcement Learning with Demonstrations``
(Nair et al., 2018) adds to the actor's loss a behaviour-cloning term on a minibatch of
demonstrations, kept only where the critic rates the demonstrated action above the
actor's own (the Q-filter), so that the actor leaves a demonstration once it has found
better. It holds the pretrained actor where the critic does not yet know better, which is
most of the early run on a sparse task.

For TRPO, DAPG (``Learning Complex Dexterous Manipulation with Deep Reinforcement Learning
and Demonstrations``, Rajeswaran et al., 2018) lets every demonstrated step join each
batch as a sample with advantage ``lambda_0 lambda_1^k max A`` at iteration ``k`` (``max A``
the batch's largest advantage): :func:`dapg_demo_advantage` computes it and
:func:`~r3l_torchrl.objectives.trpo_step` takes the step.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["dapg_demo_advantage", "demo_bc_loss", "q_filtered_bc"]


def dapg_demo_advantage(advantage: torch.Tensor, weight: float, decay: float, iteration: int) -> float:
    """DAPG's advantage of a demonstrated step at iteration ``iteration`` (from 0):
    ``weight x decay^iteration x max(advantage)``, and 0 where no advantage is positive.
    """
    if weight < 0 or not 0 < decay <= 1 or iteration < 0:
        raise ValueError(f"need weight >= 0, decay in (0, 1] and iteration >= 0, got {weight}, {decay}, {iteration}")
    return weight * decay**iteration * max(float(advantage.max()), 0.0)


def q_filtered_bc(
    action: torch.Tensor,
    demo_action: torch.Tensor,
    q_action: torch.Tensor | None = None,
    q_demo: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loss, kept)``: the mean over rows of ``||action - demo_action||^2``, a row counting
    only where ``q_demo > q_action`` (every row without the ``q``s); ``kept`` is the share of
    rows that count. ``action``, ``demo_action``: ``[N, A]``; ``q_*``: ``[N]`` or ``[N, 1]``.
    """
    if action.shape != demo_action.shape:
        raise ValueError(f"action {tuple(action.shape)} and demo_action {tuple(demo_action.shape)} differ")
    if (q_action is None) != (q_demo is None):
        raise ValueError("the Q-filter needs both q_action and q_demo (or neither)")
    error = (action - demo_action).pow(2).sum(-1)
    if q_action is None:
        keep = torch.ones_like(error)
    else:
        assert q_demo is not None  # (checked above: both or neither)
        keep = (q_demo.reshape(error.shape) > q_action.reshape(error.shape)).to(error.dtype)
    return (keep * error).mean(), keep.mean()


def demo_bc_loss(loss: Any, demos: TensorDictBase, *, q_filter: bool = True) -> TensorDict:
    """The behaviour-cloning term of ``loss``'s actor (a TorchRL ``DDPGLoss`` or ``TD3Loss``) on ``demos``.

    ``demos`` holds ``observation`` and the demonstrated ``action`` (TorchRL's keys, the
    actor's and critic's in-keys). Returns ``loss_bc`` (differentiable in the actor's
    parameters only: the Q-filter reads the critic without a gradient; TD3's first critic,
    the one its actor's loss reads) and ``bc_kept``, the share of demonstration steps the
    filter kept.
    """
    actor = loss.actor_network
    if hasattr(loss, "qvalue_network"):  # TD3Loss: its critics' parameters are stacked
        critic, critic_params = loss.qvalue_network, loss.qvalue_network_params[0]
    else:
        critic, critic_params = loss.value_network, loss.value_network_params
    action_key = actor.out_keys[0]
    demo_action = demos.get(action_key)
    with loss.actor_network_params.to_module(actor):
        ours = actor(demos.select(*actor.in_keys).copy()).get(action_key)
    q_ours = q_demo = None
    if q_filter:
        value_key = critic.out_keys[0]
        obs = demos.select(*(k for k in critic.in_keys if k != action_key))
        with torch.no_grad(), critic_params.to_module(critic):
            q_ours = critic(obs.clone().set(action_key, ours.detach())).get(value_key)
            q_demo = critic(obs.clone().set(action_key, demo_action)).get(value_key)
    value, kept = q_filtered_bc(ours, demo_action, q_ours, q_demo)
    return TensorDict({"loss_bc": value, "bc_kept": kept.detach()}, batch_size=[])
