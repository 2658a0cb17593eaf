"""``Run``: what a refinement step works with, in one typed object."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tensordict import TensorDict

from r3l_torchrl.envs.tasks import TaskSpec
from r3l_torchrl.train.checkpoint import Checkpoint, RunState
from r3l_torchrl.train.config import TrainConfig
from r3l_torchrl.train.tracking import Tracker

__all__ = ["Run", "linear_decay"]


def linear_decay(begin: float, end: float, timestep: int, start: int, total: int) -> float:
    """``begin`` at ``start``, ``end`` at ``total``, linear between (and held beyond ``total``)."""
    frac = min(max((timestep - start) / max(1, total - start), 0.0), 1.0)
    return begin + (end - begin) * frac


@dataclass
class Run:
    """One training run as the refinement loops see it.

    Attributes:
        cfg: the settings.
        task: the task's data.
        env: the batched RL env (``make_rl_env``).
        actor: the policy (``make_actor``), BC-pretrained when there were demonstrations.
        state: the run's progress, saved in every checkpoint.
        tracker: wandb and CSV.
        checkpoint: where progress is saved.
        demos: the demonstrations' replay buffer (empty for the vanilla baseline).
        bar: the progress bar over timesteps.
        evaluate: ``() -> {"return", "success_rate", "episode_length"}`` on the
            evaluation envs (the same start states every time).
        explored: every transition exploration took and the relabelled demonstrations
            (``--ddpg-explored-transitions``), else ``None``.
    """

    cfg: TrainConfig
    task: TaskSpec
    env: Any
    actor: Any
    state: RunState
    tracker: Tracker
    checkpoint: Checkpoint
    demos: Any
    bar: Any
    evaluate: Callable[[], dict[str, float]]
    explored: TensorDict | None = None

    def maybe_evaluate(self, save: Callable[[], None]) -> None:
        """Every ``eval_every`` iterations: evaluates, logs ``eval/``, then ``save()``."""
        if self.state.iteration % self.cfg.eval_every:
            return
        ev = self.state.evaluate(self.evaluate)
        self.tracker.log(
            {
                "eval/return": ev["return"],
                "eval/success_rate": ev["success_rate"],
                "eval/episode_length": ev["episode_length"],
            },
            self.state.timestep,
        )
        save()
