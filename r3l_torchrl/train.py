"""``r3l train``: explore -> pretrain -> refine, the whole R3L pipeline, in one linear script.

1. Explore: :class:`~r3l_torchrl.collectors.R3LCollector` grows trees until ``n_demos``
   are solved (``--explore-workers N``: N at once, on TorchRL's multi-process or Ray
   collectors) and their demonstrations go into a TorchRL replay buffer. Its timesteps
   start the run's timestep axis (the paper's dashed offset). ``--no-explore`` skips
   steps 1 and 2: the vanilla baseline (same algorithm, Gaussian exploration noise,
   random init).
2. Pretrain: behaviour cloning of the Gaussian MLP actor on the demonstrations.
3. Refine: TRPO (:class:`~r3l_torchrl.objectives.TRPOLoss`, :func:`~r3l_torchrl.objectives.trpo_step`)
   with the linear feature baseline and GAE, or DDPG (TorchRL's ``DDPGLoss`` and
   ``SoftUpdate``, the demonstrations mixed into the replay buffer, Gaussian action
   noise decaying from 0.3 to 0.05, the actor's mean network BC-pretrained; with
   ``--ddpg-bc-weight``, a Q-filtered behaviour-cloning term on the demonstrations in
   the actor's loss, not the paper's), on batched environments. ``--trpo-bc-weight``
   gives TRPO DAPG's augmented gradient on the demonstrations (not the paper's either).

Tracking: wandb (``--wandb auto``: online when an account is configured, offline
otherwise; ``wandb sync`` uploads later) and CSV beside it; the whole config is logged;
metrics are grouped ``explore/``, ``pretrain/``, ``train/``, ``eval/``. Evaluation is
deterministic (the policy's mean): undiscounted return and goal success rate.
A checkpoint is written (atomically) after every evaluation; ``--resume DIR``
continues from it. ``DIR/summary.json`` holds the results and the evaluation curve.
"""

from __future__ import annotations

import dataclasses
import os
import random
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from r3l_torchrl._io import atomic_file, code_version, write_json
from r3l_torchrl.planning.factory import LOCAL_POLICIES

__all__ = ["TrainConfig", "ddpg_update", "evaluate", "is_flat_batch", "make_rl_env", "refine_ddpg",
           "refine_trpo", "train"]

ALGOS = ("trpo", "ddpg", "vime-trpo")  # vime-trpo: TRPO with --intrinsic vime


@dataclass
class TrainConfig:
    """Settings of ``r3l train`` (defaults: R3L-TRPO on sparse MountainCar, minutes on a CPU)."""

    task: str = field(default="r3l/MountainCarSparse-v0", metadata={"help": "task id"})
    algo: str = field(default="trpo", metadata={"help": "RL algorithm", "choices": list(ALGOS)})
    seed: int = field(default=0, metadata={"help": "seeds torch, numpy, exploration and the envs"})
    out: str | None = field(default=None, metadata={
        "help": "output folder (default runs/train/<task>-<algo>-seed<seed>)"})
    explore: bool = field(default=True, metadata={
        "help": "R3L exploration and pretraining first (--no-explore: the vanilla baseline)"})
    total_timesteps: int = field(default=200_000, metadata={
        "help": "timestep budget, exploration included (one axis, as the paper plots it)"})
    n_demos: int = field(default=10, metadata={"help": "demonstrations from R3L exploration"})
    explore_budget: int = field(default=50_000, metadata={"help": "timesteps per exploration run"})
    p_g: float = field(default=0.05, metadata={"help": "goal sampling probability"})
    goal_connect: int = field(default=0, metadata={
        "help": "exploration: after a goal-biased extension, up to this many more toward the "
                "same sample while they get closer (0: the paper's planner)"})
    goal_subspace: bool = field(default=False, metadata={
        "help": "exploration: goal-biased samples find the nearest node and steer in the goal "
                "dimensions only"})
    goal_lookahead: float = field(default=0.0, metadata={
        "help": "exploration, with --goal-subspace: goal-biased samples pick the node whose "
                "extrapolation s + L (s - s_parent) is nearest (0: s itself; 1 helps Reacher)"})
    goal_tries: int = field(default=0, metadata={
        "help": "exploration, with --goal-subspace: a node answers at most this many "
                "goal-biased samples (0: no limit; 10 for Hand Reach)"})
    explore_local_policy: str = field(default="blr", metadata={
        "help": "exploration's local policy pi_l (residual: for position-controlled Hand Reach)",
        "choices": list(LOCAL_POLICIES)})
    hindsight: int = field(default=0, metadata={
        "help": "exploration: demonstrations relabelled from each run's tree for goals it reached "
                "(tasks that keep the goal in the state: Reacher; 0: the paper's demonstrations only)"})
    goal_at_rest: float = field(default=0.0, metadata={
        "help": "exploration: success only at a goal state whose velocities are all within "
                "this of zero, in the env's units (for goals that must be held: Pendulum, "
                "Cartpole Swingup; 0: the task's goal set, the paper's)"})
    explore_seed_stride: int = field(default=1000, metadata={
        "help": "exploration run r of training seed s is seeded s * STRIDE + r (1000: no two "
                "training seeds share a run while each takes fewer than 1000 runs; 1: "
                "consecutive seeds share most runs, as the committed stride-1 learning curves "
                "did, whose configs pin it)"})
    explore_expand_batch: int = field(default=1, metadata={
        "help": "nodes expanded per exploration iteration (batched dynamics; 1: the paper's)"})
    explore_workers: int = field(default=1, metadata={
        "help": "parallel R3L exploration workers (TorchRL's multi-process or Ray collectors)"})
    explore_backend: str = field(default="process", metadata={
        "help": "where exploration workers run (ray: local, or the cluster at RAY_ADDRESS)",
        "choices": ["process", "ray"]})
    bc_steps: int = field(default=1000, metadata={"help": "behaviour-cloning gradient steps"})
    bc_lr: float = field(default=1e-3, metadata={"help": "behaviour-cloning Adam learning rate"})
    bc_batch_size: int = field(default=256, metadata={"help": "behaviour-cloning minibatch"})
    num_envs: int = field(default=20, metadata={
        "help": "parallel envs; a TRPO batch is num_envs x horizon steps"})
    gamma: float | None = field(default=None, metadata={
        "help": "discount (default 0.99; 0.999 for Acrobot and Cartpole Swingup)"})
    gae_lambda: float = field(default=1.0, metadata={"help": "GAE lambda (1: Monte Carlo returns)"})
    baseline: str = field(default="linear", metadata={
        "help": "TRPO baseline: the paper's linear features, or a value network (use with "
                "--gae-lambda 0.95)", "choices": ["linear", "value"]})
    value_normalize: bool = field(default=False, metadata={
        "help": "--baseline value: the network regresses standardised targets, its output "
                "layer rescaled at each fit so predictions are kept (PopArt's step; off: it "
                "climbs from 0 to the returns' scale over many batches)"})
    max_kl: float = field(default=0.01, metadata={"help": "TRPO trust region"})
    skip_flat_batches: bool = field(default=False, metadata={
        "help": "TRPO: no policy step on a batch whose rewards are all equal and whose episodes "
                "all ran to the horizon (a sparse task's batch that never reached the goal; off: "
                "the paper's TRPO steps on it)"})
    trpo_bc_weight: float = field(default=0.0, metadata={
        "help": "TRPO: every demonstrated step joins each batch as a sample with advantage "
                "W x DECAY^k x the batch's largest advantage at TRPO iteration k (DAPG, "
                "Rajeswaran et al., 2018; 0: the paper's TRPO)"})
    trpo_bc_decay: float = field(default=0.95, metadata={
        "help": "TRPO: DECAY, the per-iteration decay of --trpo-bc-weight (DAPG's lambda_1)"})
    cg_iters: int = field(default=10, metadata={"help": "conjugate-gradient iterations"})
    cg_damping: float = field(default=0.1, metadata={"help": "Fisher damping"})
    init_std: float = field(default=0.3, metadata={"help": "initial policy standard deviation"})
    ddpg_actor_lr: float = field(default=1e-5, metadata={"help": "DDPG actor learning rate"})
    ddpg_critic_lr: float = field(default=1e-3, metadata={"help": "DDPG critic learning rate"})
    ddpg_tau: float = field(default=1e-3, metadata={"help": "DDPG soft target update rate"})
    ddpg_batch_size: int = field(default=256, metadata={"help": "DDPG minibatch"})
    ddpg_buffer_size: int = field(default=1_000_000, metadata={"help": "DDPG replay buffer size"})
    ddpg_warmup: int = field(default=10_000, metadata={"help": "transitions before DDPG updates start"})
    ddpg_updates_per_step: int = field(default=4, metadata={
        "help": "DDPG updates per vectorised step (of num_envs transitions)"})
    ddpg_bc_weight: float = field(default=0.0, metadata={
        "help": "DDPG: weight of a behaviour-cloning term on a minibatch of demonstrations in "
                "the actor's loss, each update (Nair et al., 2018; 0: the paper's DDPG)"})
    ddpg_q_filter: bool = field(default=True, metadata={
        "help": "DDPG's behaviour-cloning term counts a demonstration step only where the "
                "critic rates its action above the actor's (Nair et al.'s Q-filter)"})
    noise_start: float = field(default=0.3, metadata={
        "help": "DDPG Gaussian action noise at the start (times half the action range)"})
    noise_end: float = field(default=0.05, metadata={"help": "DDPG action noise at the end"})
    intrinsic: str = field(default="none", metadata={
        "help": "intrinsic reward for TRPO: VIME's information gain (Houthooft et al., 2016)",
        "choices": ["none", "vime"]})
    vime_eta: float = field(default=1e-4, metadata={"help": "VIME bonus scale (authors: 1e-4)"})
    vime_updates: int = field(default=5000, metadata={
        "help": "VIME dynamics-model updates per TRPO batch (authors: 5000)"})
    eval_every: int = field(default=5, metadata={"help": "TRPO iterations between evaluations"})
    eval_episodes: int = field(default=20, metadata={"help": "episodes per evaluation"})
    wandb: str = field(default="auto", metadata={
        "help": "wandb mode", "choices": ["auto", "online", "offline", "disabled"]})
    progress: bool = field(default=True, metadata={"help": "show progress bars"})

    def __post_init__(self) -> None:
        from r3l_torchrl.envs import get_task
        from r3l_torchrl.explore import check_exploration_options

        task = get_task(self.task)
        if self.baseline not in ("linear", "value"):
            raise ValueError(f"--baseline must be 'linear' or 'value', got {self.baseline!r}")
        if self.value_normalize and self.baseline != "value":
            raise ValueError("--value-normalize goes with --baseline value (the linear baseline "
                             "is a closed-form fit; it has nothing to normalise)")
        if self.algo not in ALGOS:
            raise ValueError(f"--algo must be one of {ALGOS}, got {self.algo!r}")
        if self.algo == "vime-trpo":
            self.algo, self.intrinsic = "trpo", "vime"
        if self.intrinsic not in ("none", "vime"):
            raise ValueError(f"--intrinsic must be 'none' or 'vime', got {self.intrinsic!r}")
        if self.intrinsic == "vime" and self.algo != "trpo":
            raise ValueError("--intrinsic vime goes with --algo trpo (VIME-TRPO, the paper's baseline)")
        if self.vime_eta < 0 or self.vime_updates < 0:
            raise ValueError("--vime-eta and --vime-updates must be >= 0")
        for name in ("total_timesteps", "n_demos", "explore_budget", "explore_workers",
                     "explore_expand_batch", "explore_seed_stride", "bc_steps", "num_envs",
                     "eval_every", "eval_episodes", "cg_iters", "ddpg_batch_size",
                     "ddpg_buffer_size", "ddpg_updates_per_step"):
            if getattr(self, name) <= 0:
                raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(self, name)}")
        check_exploration_options(task, p_g=self.p_g, goal_connect=self.goal_connect,
                                  expand_batch=self.explore_expand_batch, hindsight=self.hindsight,
                                  goal_at_rest=self.goal_at_rest, goal_subspace=self.goal_subspace,
                                  goal_lookahead=self.goal_lookahead, goal_tries=self.goal_tries,
                                  batch_flag="--explore-expand-batch", relabels=self.explore)
        if self.gamma is None:
            self.gamma = 0.999 if ("Acrobot" in self.task or "Cartpole" in self.task) else 0.99
        if not 0.0 < self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("--gamma must be in (0, 1] and --gae-lambda in [0, 1]")
        if self.max_kl <= 0 or self.init_std <= 0:
            raise ValueError("--max-kl and --init-std must be > 0")
        if not 0 < self.ddpg_tau <= 1 or self.noise_start < 0 or self.noise_end < 0:
            raise ValueError("--ddpg-tau must be in (0, 1] and the noise levels >= 0")
        if self.ddpg_bc_weight < 0:
            raise ValueError(f"--ddpg-bc-weight must be >= 0, got {self.ddpg_bc_weight}")
        if self.trpo_bc_weight < 0 or not 0 < self.trpo_bc_decay <= 1:
            raise ValueError(f"--trpo-bc-weight must be >= 0 and --trpo-bc-decay in (0, 1], got "
                             f"{self.trpo_bc_weight} and {self.trpo_bc_decay}")
        if self.out is None:
            name = self.task.split("/")[-1]
            prefix = "r3l-" if self.explore else ""
            algo = "vime-trpo" if self.intrinsic == "vime" else self.algo
            self.out = f"runs/train/{name}-{prefix}{algo}-seed{self.seed}"


# --------------------------------------------------------------------------- small factories
def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


class Tracker:
    """wandb (online, offline or off) and CSV, with one ``log(metrics, step)``."""

    def __init__(self, cfg: TrainConfig, out: Path) -> None:
        from torchrl.record.loggers import CSVLogger

        exp = Path(cfg.out).name
        self.csv = CSVLogger(exp, log_dir=str(out / "csv"))
        self.wandb = None
        self.wandb_mode = _wandb_mode(cfg.wandb)
        if self.wandb_mode != "disabled":
            from torchrl.record.loggers import WandbLogger

            self.wandb = WandbLogger(exp, offline=self.wandb_mode == "offline", save_dir=str(out),
                                     project="r3l_torchrl", config=dataclasses.asdict(cfg))
        self.csv.log_hparams(dataclasses.asdict(cfg))

    def log(self, metrics: dict[str, float], step: int) -> None:
        for name, value in metrics.items():
            self.csv.log_scalar(name, float(value), step=step)
            if self.wandb is not None:
                self.wandb.log_scalar(name, float(value), step=step)

    def close(self) -> None:
        if self.wandb is not None:
            import wandb

            wandb.finish()


def _wandb_mode(mode: str) -> str:
    """``auto``: ``WANDB_MODE`` if set, else online with an account, offline without.

    An account is what ``wandb login`` leaves: ``WANDB_API_KEY`` or a netrc entry for
    the wandb host (checked without importing wandb, and without any network).
    """
    if mode != "auto":
        return mode
    if os.environ.get("WANDB_MODE") in ("offline", "disabled", "online"):
        return os.environ["WANDB_MODE"]
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    import netrc
    from urllib.parse import urlparse

    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname
    try:
        return "online" if netrc.netrc().authenticators(host) else "offline"
    except (OSError, netrc.NetrcParseError):
        return "offline"


def make_rl_env(task_id: str, num_envs: int, seed: int) -> Any:
    """``num_envs`` copies of a task for RL, as one batched TorchRL env with ``step_count``.

    Classic-control tasks: :class:`~r3l_torchrl.envs.batched.BatchedClassicEnv` (one
    array operation per step). The MuJoCo tasks:
    :class:`~r3l_torchrl.envs.batched.LoopedTaskEnv` (the task's envs stepped in a
    loop; gymnasium's ``SyncVectorEnv`` in a TorchRL ``GymWrapper`` collected Reacher at
    0.74x its rate, and TorchRL's ``GymEnv(num_envs=...)`` starts a process per env, a
    poor fit for a 2-core machine). Both have the same keys and partial resets.
    """
    from r3l_torchrl.envs.batched import BATCHED_TASKS, BatchedClassicEnv, LoopedTaskEnv

    if task_id in BATCHED_TASKS:
        return BatchedClassicEnv(task_id, num_envs, seed=seed)
    return LoopedTaskEnv(task_id, num_envs, seed=seed)


def _rollout_policy(actor: torch.nn.Module) -> torch.nn.Module:
    """A :func:`make_actor` policy's lean rollout path (same values); any other module as is."""
    from torchrl.modules import ProbabilisticActor

    from r3l_torchrl.modules.actor import GaussianPolicyNet, GaussianRolloutActor

    if isinstance(actor, ProbabilisticActor) and isinstance(actor.module[0].module, GaussianPolicyNet):
        return GaussianRolloutActor(actor)
    return actor


@torch.no_grad()
def evaluate(actor: torch.nn.Module, task_id: str, episodes: int, seed: int,
             env: Any = None) -> dict[str, float]:
    """Deterministic evaluation (the policy's mean): undiscounted return, goal success rate.

    Each of ``episodes`` parallel envs plays one episode from start states drawn with
    ``seed`` (the same ones at every call); success means a state of the task's goal set
    was reached (the task's own predicate on the observations). Pass ``env`` (from
    ``make_rl_env(task_id, episodes, ...)``) to reuse one across evaluations.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r3l_torchrl.envs.tasks import get_task

    task = get_task(task_id)
    policy = _rollout_policy(actor)
    own = env is None
    env = make_rl_env(task_id, episodes, seed) if own else env
    if env.batch_size != (episodes,):
        raise ValueError(f"evaluation env has batch size {tuple(env.batch_size)}, expected ({episodes},)")
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(task.horizon, policy, break_when_any_done=False)
    if own:
        env.close()
    done = rollout["next", "done"].squeeze(-1)
    alive = torch.cat([torch.ones_like(done[:, :1]), ~done[:, :-1]], dim=1).cumprod(dim=1).bool()
    returns = (rollout["next", "reward"].squeeze(-1) * alive).sum(1)
    in_goal = torch.as_tensor(task.is_goal(rollout["next", "observation"].double().numpy()))
    success = (in_goal & alive).any(1)
    return {"return": float(returns.mean()), "success_rate": float(success.float().mean()),
            "episode_length": float(alive.sum(1).float().mean())}


def is_flat_batch(batch: TensorDict) -> bool:
    """Whether a rollout batch carries no policy gradient: every reward equal, no episode ended early.

    Then every episode's return depends only on when it started, the policy gradient is
    zero, and the advantages (normalised to unit variance) are the baseline's fitting
    error, on which TRPO would take a full step at the KL bound: a random walk. A task
    whose goal ends the episode (MountainCar, Acrobot, Reacher) pays -1 at every step,
    goal or not, so there a ``("next", "terminated")`` step is what tells a success apart.
    """
    rewards = batch["next", "reward"]
    return bool((rewards == rewards.reshape(-1)[0]).all() and not batch["next", "terminated"].any())


def _advantages(batch: TensorDict, baseline, gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:
    from torchrl.objectives.value.functional import generalized_advantage_estimate

    value = baseline.predict(batch["observation"], batch["step_count"])
    next_value = baseline.predict(batch["next", "observation"], batch["next", "step_count"])
    adv, target = generalized_advantage_estimate(
        gamma, lam, value, next_value, batch["next", "reward"], batch["next", "done"],
        batch["next", "terminated"], time_dim=-2)
    return adv, target


# --------------------------------------------------------------------------- checkpoints
class Checkpoint:
    """Saves and restores named ``state_dict`` holders and the run's progress, atomically.

    :meth:`load` reads the file once (progress and random states at once);
    :meth:`restore` then hands each object its saved state, when it has one.
    """

    def __init__(self, path: Path, env: Any) -> None:
        self.path, self.env = path, env
        self._objects: dict[str, Any] = {}
        self._torch_rng: torch.Tensor | None = None

    def save(self, objects: dict[str, Any], state: dict[str, Any]) -> None:
        # The RL env's episodes in flight (DDPG carries them across iterations) and its
        # start-state generator: BatchedClassicEnv's and LoopedTaskEnv's sim_state_dict.
        sim = getattr(self.env, "sim_state_dict", None)
        payload = {"objects": {k: v.state_dict() for k, v in objects.items()}, "state": state,
                   "torch_rng": torch.get_rng_state(), "env": None if sim is None else sim()}
        atomic_file(self.path, lambda tmp: torch.save(payload, tmp))

    def load(self, state: dict[str, Any]) -> None:
        if not self.path.exists():
            return
        payload = torch.load(self.path, weights_only=False)
        self._objects = payload["objects"]
        state.update(payload["state"])
        self._torch_rng = payload["torch_rng"]
        torch.set_rng_state(self._torch_rng)
        if payload.get("env") is not None:
            self.env.load_sim_state_dict(payload["env"])
        elif payload.get("env_rng") is not None:  # a checkpoint written before sim_state_dict
            self.env._rng.bit_generator.state = payload["env_rng"]

    def restore(self, objects: dict[str, Any]) -> set[str]:
        """Loads each object's saved state; returns the names that had one.

        When the checkpoint holds all of ``objects`` it was written after they were
        built, so the random state is set again: building them (a critic's
        initialisation) drew from it after :meth:`load` had set it.
        """
        for name, obj in objects.items():
            if name in self._objects:
                obj.load_state_dict(self._objects[name])
        if self._objects and set(objects) <= set(self._objects):
            torch.set_rng_state(self._torch_rng)
        return set(objects) & set(self._objects)


class BufferState:
    """A replay buffer's filled rows and write cursor, as ``state_dict`` / ``load_state_dict``.

    TorchRL's own ``ReplayBuffer.state_dict`` holds the whole preallocated storage
    (1M rows: 650 MB on Hand Reach), written at every checkpoint.
    """

    def __init__(self, buffer: Any) -> None:
        self.buffer = buffer

    def state_dict(self) -> dict[str, Any]:
        n = len(self.buffer)
        return {"rows": self.buffer[:n] if n else None, "writer": self.buffer.writer.state_dict()}

    def load_state_dict(self, saved: dict[str, Any]) -> None:
        if len(self.buffer):
            raise RuntimeError("BufferState.load_state_dict needs an empty buffer")
        if saved["rows"] is not None:
            self.buffer.extend(saved["rows"])
        self.buffer.writer.load_state_dict(saved["writer"])


def _maybe_evaluate(cfg: TrainConfig, run_eval, state: dict, tracker: Tracker, save) -> None:
    """Evaluates every ``eval_every`` iterations, logs ``eval/``, then checkpoints."""
    if state["iteration"] % cfg.eval_every:
        return
    ev = run_eval()
    state["curve"].append((state["timestep"], ev["return"], ev["success_rate"]))
    tracker.log({"eval/return": ev["return"], "eval/success_rate": ev["success_rate"],
                 "eval/episode_length": ev["episode_length"]}, state["timestep"])
    save()


# --------------------------------------------------------------------------- refinement
def refine_trpo(cfg: TrainConfig, task: Any, env: Any, actor: Any, state: dict, tracker: Tracker,
                checkpoint: Checkpoint, demos: Any, bar: Any, run_eval: Any) -> None:
    """TRPO iterations of ``num_envs x horizon`` steps until the budget is spent."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from r3l_torchrl.objectives import (
        LinearFeatureBaseline,
        TRPOLoss,
        ValueNetworkBaseline,
        dapg_demo_advantage,
        trpo_step,
    )

    baseline = (LinearFeatureBaseline() if cfg.baseline == "linear"
                else ValueNetworkBaseline(task.state_low, task.state_high,
                                          normalize_targets=cfg.value_normalize))
    loss = TRPOLoss(actor, max_kl=cfg.max_kl, damping=cfg.cg_damping, cg_iters=cfg.cg_iters)
    objects: dict[str, Any] = {"actor": actor, "baseline": baseline}
    vime = None
    if cfg.intrinsic == "vime":
        from r3l_torchrl.modules.vime import VIME

        vime = objects["vime"] = VIME(task.state_dim, env.action_spec.shape[-1], eta=cfg.vime_eta,
                                      updates_per_batch=cfg.vime_updates, seed=cfg.seed)
    checkpoint.restore(objects)
    batch_steps = cfg.num_envs * task.horizon
    policy = _rollout_policy(actor)
    dapg = None  # every demonstrated step, for DAPG's term
    if cfg.trpo_bc_weight > 0 and demos is not None and len(demos) > 0:
        dapg = demos[:].select("observation", "action")
    while state["timestep"] + batch_steps <= cfg.total_timesteps:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            batch = env.rollout(task.horizon, policy, break_when_any_done=False)
        state["timestep"] += batch_steps
        state["iteration"] += 1
        extrinsic = float(batch["next", "reward"].sum())
        if vime is not None:  # the bonus from the model before it sees this batch
            bonus = vime.bonus(batch)
            tracker.log({"train/vime_bonus": float(bonus.mean()),
                         **{f"train/vime_{k}": v for k, v in vime.update(batch).items()}},
                        state["timestep"])
            batch["next", "reward"] = batch["next", "reward"] + bonus.to(batch["next", "reward"].dtype)
        adv, target = _advantages(batch, baseline, cfg.gamma, cfg.gae_lambda)
        baseline.fit(batch["observation"], batch["step_count"], target)
        flat = batch.reshape(-1)
        adv = adv.reshape(-1)
        flat["advantage"] = (adv - adv.mean()) / (adv.std() + 1e-8)
        flat_batch = is_flat_batch(batch)
        if cfg.skip_flat_batches and flat_batch:
            info = {"kl": 0.0, "improvement": 0.0, "accepted": False, "backtracks": 0}
        elif dapg is not None:
            w = dapg_demo_advantage(flat["advantage"], cfg.trpo_bc_weight, cfg.trpo_bc_decay,
                                    state["iteration"] - 1)
            info = {**trpo_step(loss, flat, demos=dapg, demo_advantage=w).to_dict(), "demo_advantage": w}
        else:
            info = trpo_step(loss, flat)
        episodes = max(int(batch["next", "done"].sum()), 1)
        tracker.log({"train/kl": info["kl"], "train/improvement": info["improvement"],
                     "train/accepted": info["accepted"], "train/backtracks": info["backtracks"],
                     "train/flat_batch": flat_batch,
                     "train/policy_std": float(actor.module[0].module.log_std.detach().exp().mean()),
                     "train/batch_return": extrinsic / episodes,
                     "train/episodes": episodes,
                     **{f"train/{k}": info[k] for k in ("demo_advantage", "demo_log_prob") if k in info}},
                    state["timestep"])
        bar.update(batch_steps)
        _maybe_evaluate(cfg, run_eval, state, tracker, lambda: checkpoint.save(objects, state))


def ddpg_update(loss: Any, batch: TensorDict, opt_actor: torch.optim.Optimizer,
                opt_critic: torch.optim.Optimizer, target_update: Any, *,
                demos: TensorDict | None = None, bc_weight: float = 0.0,
                q_filter: bool = True) -> dict[str, float]:
    """One DDPG step: critic and actor gradients from ``DDPGLoss``, then the soft target update.

    With ``demos`` and ``bc_weight > 0``, the actor's loss gains ``bc_weight`` times the
    behaviour-cloning term on those demonstration steps
    (:func:`~r3l_torchrl.objectives.demo_bc_loss`, Q-filtered unless ``q_filter`` is off).
    """
    from r3l_torchrl.objectives import demo_bc_loss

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


def refine_ddpg(cfg: TrainConfig, task: Any, env: Any, actor: Any, state: dict, tracker: Tracker,
                checkpoint: Checkpoint, demos: Any, bar: Any, run_eval: Any) -> None:
    """DDPG with the demonstrations in its replay buffer; noise decays 0.3 -> 0.05."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

    from r3l_torchrl.modules.actor import deterministic_actor, make_critic

    policy = deterministic_actor(actor)
    critic = make_critic(task, env.action_spec.shape[-1])
    loss = DDPGLoss(policy, critic, delay_actor=True, delay_value=True)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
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
    start = state.setdefault("rl_start", state["timestep"])  # the noise decays from here
    n = cfg.num_envs
    per_iteration = n * task.horizon
    # An iteration is a block of num_envs x horizon timesteps of the whole axis. A fresh
    # R3L run starts in the block of its exploration offset: without this the counter
    # caught up one vectorised step at a time, evaluating at every eval_every-th of them.
    state["iteration"] = max(state["iteration"], state["timestep"] // per_iteration)
    # A resumed run goes on with its episodes (the env's states came with the checkpoint).
    td = state.pop("ddpg_root", None)
    if td is None or getattr(env, "sim_state_dict", None) is None:
        td = env.reset()
    with_bc = cfg.ddpg_bc_weight > 0 and demos is not None and len(demos) > 0
    losses = {"loss_actor": 0.0, "loss_value": 0.0, **({"loss_bc": 0.0, "bc_kept": 0.0} if with_bc else {})}

    def save() -> None:
        checkpoint.save(objects, {**state, "ddpg_root": td})

    while state["timestep"] + n <= cfg.total_timesteps:
        frac = (state["timestep"] - start) / max(1, cfg.total_timesteps - start)
        sigma = cfg.noise_start + (cfg.noise_end - cfg.noise_start) * frac
        with torch.no_grad():
            td = policy(td)
            noisy = td["action"] + sigma * half_range * torch.randn_like(td["action"])
            td["action"] = torch.maximum(torch.minimum(noisy, high), low)
        td, next_root = env.step_and_maybe_reset(td)
        buffer.extend(td.select(*_TRANSITION_KEYS).clone())
        td = next_root
        state["timestep"] += n
        bar.update(n)
        if len(buffer) >= cfg.ddpg_warmup:
            for _ in range(cfg.ddpg_updates_per_step):
                bc = demos.sample(cfg.ddpg_batch_size) if with_bc else None
                losses = ddpg_update(loss, buffer.sample(), opt_actor, opt_critic, target_update,
                                     demos=bc, bc_weight=cfg.ddpg_bc_weight, q_filter=cfg.ddpg_q_filter)
        if state["timestep"] // per_iteration > state["iteration"]:
            state["iteration"] += 1
            tracker.log({**{f"train/{k}": v for k, v in losses.items()},
                         "train/noise_std": sigma, "train/buffer": len(buffer)}, state["timestep"])
            _maybe_evaluate(cfg, run_eval, state, tracker, save)


REFINE = {"trpo": refine_trpo, "ddpg": refine_ddpg}


# --------------------------------------------------------------------------- the pipeline
def train(cfg: TrainConfig, *, resume: bool = False) -> dict[str, Any]:
    """Runs the pipeline; returns the summary written to ``summary.json``."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from tqdm import tqdm

    from r3l_torchrl.collectors import collect_demonstrations
    from r3l_torchrl.envs.tasks import get_task
    from r3l_torchrl.modules.actor import make_actor
    from r3l_torchrl.planning import task_success
    from r3l_torchrl.pretrain import pretrain_bc

    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    if not resume and (out / "checkpoint.pt").exists():
        raise SystemExit(f"{out} already holds a run; pass --resume {out} or another --out")
    write_json(out / "config.json", dataclasses.asdict(cfg))
    _seed_everything(cfg.seed)
    torch.set_num_threads(1)  # small MLPs: intra-op threads cost more than they bring
    task = get_task(cfg.task)
    env = make_rl_env(cfg.task, cfg.num_envs, cfg.seed)
    # DDPG's actor is this policy's mean: bounded, as DDPG's actors are (Lillicrap et al.;
    # garage's tanh output), since the critic's action gradient pushed an unbounded mean
    # far out of the action range (|a| 2.5-21 on MountainCar), where the env's clipping
    # made it a constant action.
    space = env.action_spec.space  # [num_envs, action_dim]; every row has the same bounds
    bounds = (space.low[0], space.high[0]) if cfg.algo == "ddpg" else None
    actor = make_actor(task, env.action_spec.shape[-1], init_std=cfg.init_std, action_bounds=bounds)
    eval_env = make_rl_env(cfg.task, cfg.eval_episodes, cfg.seed + 10_000)

    def run_eval() -> dict[str, float]:  # the same start states at every evaluation
        return evaluate(actor, cfg.task, cfg.eval_episodes, cfg.seed + 10_000, env=eval_env)

    checkpoint = Checkpoint(out / "checkpoint.pt", env)
    tracker = Tracker(cfg, out)
    state: dict[str, Any] = {"timestep": 0, "iteration": 0, "explore_timesteps": 0, "curve": [],
                             "explore": None, "pretrain": None}
    if resume:
        checkpoint.load(state)
    # The code each stretch of the run ran (a resumed run may run newer code).
    version = code_version()
    codes = state.setdefault("code", [])
    if not codes or {k: v for k, v in codes[-1].items() if k != "from_timestep"} != version:
        codes.append({"from_timestep": state["timestep"], **version})
    say = (lambda msg: print(msg, file=sys.stderr)) if cfg.progress else (lambda msg: None)

    # 1-2. explore and pretrain (skipped by --no-explore; resumed runs keep their demos)
    demos = TensorDictReplayBuffer(storage=LazyTensorStorage(1_000_000), batch_size=cfg.bc_batch_size)
    demo_path = out / "demos"
    if cfg.explore and state["explore"] is None:
        found = collect_demonstrations(
            cfg.task, n_demos=cfg.n_demos, num_workers=cfg.explore_workers,
            backend=cfg.explore_backend, frames_per_batch=2000, budget=cfg.explore_budget,
            p_g=cfg.p_g, goal_connect=cfg.goal_connect, goal_subspace=cfg.goal_subspace,
            goal_lookahead=cfg.goal_lookahead, goal_tries=cfg.goal_tries,
            local_policy=cfg.explore_local_policy, hindsight=cfg.hindsight,
            success=task_success(task, cfg.goal_at_rest),
            expand_batch=cfg.explore_expand_batch, seed=cfg.seed * cfg.explore_seed_stride,
            progress=cfg.progress)
        used = {int(d["collector", "traj_ids"][0]) for d in found.demonstrations}
        solved = [r for r in found.runs if r.run in used]
        state["explore_timesteps"] = state["timestep"] = found.timesteps
        state["explore"] = {
            "runs": len(found.runs), "demos": len(solved), "timesteps": found.timesteps,
            "demo_return": float(np.mean([r.demo_return for r in solved])) if solved else None,
            "hindsight_demos": len(found.hindsight),
        }
        if solved or found.hindsight:
            flat = torch.cat(found.demonstrations + found.hindsight)
            demos.extend(flat)
            flat.memmap(demo_path)
        tracker.log({"explore/timesteps": found.timesteps, "explore/demos": len(solved),
                     "explore/runs": len(found.runs), "explore/hindsight_demos": len(found.hindsight),
                     **({"explore/demo_return": state["explore"]["demo_return"]} if solved else {})}, 0)
        say(f"explore: {len(solved)}/{len(found.runs)} runs solved in {found.timesteps} timesteps"
            + (f", {len(found.hindsight)} relabelled demonstrations" if cfg.hindsight else ""))
        if len(demos):
            history = pretrain_bc(actor, demos, steps=cfg.bc_steps, lr=cfg.bc_lr)
            ev = run_eval()
            state["pretrain"] = {"bc_loss": history[-1][1], "eval_return": ev["return"],
                                 "eval_success_rate": ev["success_rate"]}
            tracker.log({"pretrain/bc_loss": history[-1][1], "pretrain/eval_return": ev["return"],
                         "pretrain/eval_success_rate": ev["success_rate"]}, state["timestep"])
            state["curve"].append((state["timestep"], ev["return"], ev["success_rate"]))
            say(f"pretrain: BC loss {history[-1][1]:.4f}, success {ev['success_rate']:.0%}, "
                f"return {ev['return']:.1f}")
            checkpoint.save({"actor": actor}, state)
    elif demo_path.exists():
        demos.extend(TensorDict.load_memmap(demo_path).clone())

    # 3. refine
    bar = tqdm(total=cfg.total_timesteps, initial=min(state["timestep"], cfg.total_timesteps),
               unit="step", desc=cfg.algo, disable=not cfg.progress, file=sys.stderr)
    REFINE[cfg.algo](cfg, task, env, actor, state, tracker, checkpoint, demos, bar, run_eval)
    bar.close()
    final = run_eval()
    if not state["curve"] or state["curve"][-1][0] != state["timestep"]:
        state["curve"].append((state["timestep"], final["return"], final["success_rate"]))
        tracker.log({"eval/return": final["return"], "eval/success_rate": final["success_rate"]},
                    state["timestep"])
    torch.save(actor.state_dict(), out / "policy.pt")
    summary = {
        "algo": "vime-trpo" if cfg.intrinsic == "vime" else cfg.algo, "task": cfg.task,
        "seed": cfg.seed, "explore": cfg.explore,
        "total_timesteps": state["timestep"], "explore_timesteps": state["explore_timesteps"],
        "iterations": state["iteration"],
        "final_eval_return": final["return"], "final_eval_success_rate": final["success_rate"],
        "eval_curve": [[t, r] for t, r, _ in state["curve"]],
        "eval_success_curve": [[t, s] for t, _, s in state["curve"]],
        "exploration": state["explore"], "pretrain": state["pretrain"], "code": state["code"],
        "wandb_mode": tracker.wandb_mode, "wall_seconds": round(time.perf_counter() - t0, 2),
    }
    write_json(out / "summary.json", summary)
    tracker.close()
    say(f"final: success {final['success_rate']:.0%}, return {final['return']:.1f} "
        f"after {state['timestep']} timesteps ({summary['wall_seconds']} s); {out}/summary.json")
    return summary
