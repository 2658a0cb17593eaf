"""Behaviour cloning: the policy's mean regressed onto the demonstrations' actions.

TorchRL's ``BCLoss`` evaluated with the actor's mean (``ExplorationType.DETERMINISTIC``).
With ``loss="l2"`` (the default) it is the authors' scheme: MSE between the policy mean
and the demonstrated action, the log-std kept at its initial value. ``loss="l1"`` fits
the conditional median instead. R3L's local policy takes a uniform random action a
fifth of the time, so where the demonstrations saturate the torque, their mean action
is pulled toward zero and their median is not. Observations are the env's own; the actor
normalises them itself, exactly as it will during RL.
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import BCLoss

from r3l_torchrl.modules.actor import policy_mean_parameters

__all__ = ["pretrain_bc"]

_BC_ANNOTATION_WARNING = r"The name \w+ wasn't part of the annotations"


def pretrain_bc(
    actor: torch.nn.Module,
    replay_buffer,
    *,
    steps: int = 2000,
    lr: float = 1e-3,
    loss: str = "l2",
    log_every: int = 100,
    callback=None,
) -> list[tuple[int, float]]:
    """Behaviour-clones ``actor`` on samples from ``replay_buffer`` (``observation``, ``action``).

    Args:
        actor: a ``ProbabilisticActor`` (see :func:`r3l_torchrl.modules.make_actor`).
        replay_buffer: a TorchRL replay buffer holding the demonstrations (its
            ``batch_size`` is the minibatch).

    Keyword Args:
        steps: gradient steps.
        lr: Adam learning rate.
        loss: ``"l2"`` (the mean action) or ``"l1"`` (the median action).
        log_every: steps between recorded losses.
        callback: ``(step, loss) -> None``, called at each recorded step.

    Returns:
        ``(step, loss)`` pairs.

    Raises:
        ValueError: an empty buffer, a non-positive number of steps or another loss.
    """
    if len(replay_buffer) == 0:
        raise ValueError("behaviour cloning needs demonstrations: the replay buffer is empty")
    if steps <= 0:
        raise ValueError(f"steps must be > 0, got {steps}")
    if loss not in ("l2", "l1"):
        raise ValueError(f"loss must be 'l2' or 'l1', got {loss!r}")
    with warnings.catch_warnings():
        # TorchRL 0.14.1's BCLoss does not declare its own functional attributes, so
        # building one warns "The name target_actor_network_params wasn't part of the
        # annotations" on every run; nothing is wrong with the loss.
        warnings.filterwarnings("ignore", message=_BC_ANNOTATION_WARNING, category=UserWarning)
        loss_fn = BCLoss(actor, loss_function=loss)
    params = policy_mean_parameters(actor)
    optim = torch.optim.Adam(params, lr=lr)
    history: list[tuple[int, float]] = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a small MLP: intra-op threads cost more than they bring
    try:
        _fit(loss_fn, optim, replay_buffer, steps, log_every, callback, history)
    finally:
        torch.set_num_threads(threads)
    return history


def _fit(loss_fn, optim, replay_buffer, steps, log_every, callback, history) -> None:
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for step in range(1, steps + 1):
            batch: TensorDictBase = replay_buffer.sample()
            loss = loss_fn(batch.select("observation", "action"))["loss_bc"]
            optim.zero_grad()
            loss.backward()
            optim.step()
            if step % log_every == 0 or step == steps:
                history.append((step, float(loss.detach())))
                if callback is not None:
                    callback(step, float(loss.detach()))
