"""``r3l explore``: R3L exploration runs on a task, written to a folder.

One linear script: run the runs (one at a time, or ``--workers N`` at once on
TorchRL's multi-process or Ray collectors, see
:func:`~r3l_torchrl.collectors.collect_demonstrations`), showing progress; each
finished run is written atomically by the worker that made it; then write the
demonstrations, the tree figure and ``summary.json``. Runs are independent by seed
(run ``r`` uses ``seed + r``), so a rerun with the same ``--out`` skips finished runs
and continues exactly as the uninterrupted command would have.

Writes into ``--out``:

* ``demos/``: every demonstration in one flat TensorDict ``[sum of T]`` (TorchRL's
  layout; ``("collector", "traj_ids")`` tells the runs apart, each step carries its
  ``"snapshot"``), saved with ``TensorDict.memmap``;
* ``trees/run_XXX/``: each run's whole tree (``SearchTree.as_tensordict``, memmap);
* ``tree.png``: the first run's tree and solution in the task's first two state
  dimensions, normalised to [-1, 1] (the paper's Figure 2);
* ``summary.json``: the config, a ``runs`` list (``seed``, ``success``, ``timesteps``,
  ``trajectory_length``), and ``wall_seconds`` of the command.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from r3l_torchrl._io import atomic_dir, code_version, write_json
from r3l_torchrl.planning.factory import LOCAL_POLICIES
from r3l_torchrl.planning.rrt import DEFAULT_STEER_STEP, check_goal_lookahead, check_goal_tries

__all__ = ["ExploreConfig", "RunWriter", "explore", "plot_tree"]


def check_exploration_options(task: Any, *, p_g: float, goal_connect: int, expand_batch: int,
                              hindsight: int, goal_at_rest: float, goal_subspace: bool = False,
                              goal_lookahead: float = 0.0, goal_tries: int = 0,
                              batch_flag: str = "--expand-batch", relabels: bool = True) -> None:
    """The exploration options ``r3l explore`` and ``r3l train`` share, checked alike.

    Args:
        task: the :class:`~r3l_torchrl.envs.TaskSpec` explored.
        batch_flag: the command's name for ``expand_batch``, for the message.
        relabels: whether hindsight relabelling will run (``r3l train --no-explore``
            explores nothing, so its ``hindsight`` needs no goal in the state).

    Raises:
        ValueError: naming the option and the value it got.
    """
    from r3l_torchrl.planning import task_success

    if not 0.0 <= p_g <= 1.0:
        raise ValueError(f"--p-g must be in [0, 1], got {p_g}")
    if goal_connect < 0:
        raise ValueError(f"--goal-connect must be >= 0, got {goal_connect}")
    if goal_connect and expand_batch > 1:
        raise ValueError(f"--goal-connect needs {batch_flag} 1 (one extension at a time)")
    check_goal_lookahead(goal_lookahead, goal_subspace, names=("--goal-lookahead", "--goal-subspace"))
    check_goal_tries(goal_tries, goal_subspace, names=("--goal-tries", "--goal-subspace"))
    if goal_tries and expand_batch > 1:
        raise ValueError(f"--goal-tries needs {batch_flag} 1 (the serial planner)")
    if hindsight < 0:
        raise ValueError(f"--hindsight must be >= 0, got {hindsight}")
    try:
        task_success(task, goal_at_rest)
    except ValueError as e:
        raise ValueError(f"--goal-at-rest: {e}") from None
    if hindsight and relabels and task.hindsight is None:
        raise ValueError(f"--hindsight: {task.id} keeps no goal in its state, so its paths "
                         "cannot be relabelled")


@dataclass
class ExploreConfig:
    """Settings of ``r3l explore``."""

    task: str = field(default="r3l/MountainCarSparse-v0", metadata={"help": "task id"})
    seed: int = field(default=0, metadata={"help": "base seed; run r uses seed + r"})
    out: str | None = field(default=None, metadata={
        "help": "output folder (default runs/explore/<task>-seed<seed>)"})
    budget: int = field(default=50_000, metadata={
        "help": "timesteps per run (the paper's k), discarded steps included"})
    p_g: float = field(default=0.05, metadata={"help": "goal sampling probability"})
    local_policy: str = field(default="blr", metadata={
        "help": "local policy pi_l (residual: the node's own action plus a learned linear "
                "correction, for position-controlled Hand Reach)", "choices": list(LOCAL_POLICIES)})
    steer_step: float | None = field(default=DEFAULT_STEER_STEP, metadata={
        "help": "steering step toward s_rand in normalised space ('none': to s_rand)"})
    goal_subspace: bool = field(default=False, metadata={
        "help": "goal-biased samples: nearest node and steering in the goal dimensions only"})
    goal_connect: int = field(default=0, metadata={
        "help": "after a goal-biased extension, up to this many more toward the same sample "
                "while they get closer (0: the paper's one)"})
    goal_lookahead: float = field(default=0.0, metadata={
        "help": "with --goal-subspace: goal-biased samples pick the node whose extrapolation "
                "s + L (s - s_parent) is nearest in the goal dimensions (0: s itself; "
                "1 helps Reacher)"})
    goal_tries: int = field(default=0, metadata={
        "help": "with --goal-subspace: a node answers at most this many goal-biased samples, "
                "then leaves the goal-dimension index (0: no limit; 10 for Hand Reach)"})
    goal_at_rest: float = field(default=0.0, metadata={
        "help": "success only at a goal state whose velocities are all within this of zero, in "
                "the env's units (for goals that must be held: Pendulum, Cartpole Swingup; "
                "0: the task's goal set, the paper's)"})
    hindsight: int = field(default=0, metadata={
        "help": "also relabel up to this many demonstrations from each run's tree for goals it "
                "reached, into DIR/hindsight_demos (tasks that keep the goal in the state: Reacher)"})
    expand_batch: int = field(default=1, metadata={
        "help": "nodes expanded per planner iteration through batched dynamics (1: the paper's)"})
    expand_device: str | None = field(default=None, metadata={
        "help": "device of the batched classic-control dynamics (default NumPy; e.g. cuda)"})
    n_demos: int = field(default=1, metadata={"help": "demonstrations wanted"})
    max_runs: int | None = field(default=None, metadata={"help": "most runs (default 2 * n-demos)"})
    workers: int = field(default=1, metadata={
        "help": "parallel R3L workers, one tree each at a time (TorchRL's multi-process or "
                "Ray collectors)"})
    backend: str = field(default="process", metadata={
        "help": "where the workers run: processes on this machine, or Ray actors (local or "
                "a cluster: set RAY_ADDRESS)", "choices": ["process", "ray"]})
    progress: bool = field(default=True, metadata={"help": "show progress bars"})

    def __post_init__(self) -> None:
        from r3l_torchrl.envs import get_task

        task = get_task(self.task)
        if self.budget <= 0:
            raise ValueError(f"--budget must be a positive number of timesteps, got {self.budget}")
        if self.n_demos <= 0:
            raise ValueError(f"--n-demos must be > 0, got {self.n_demos}")
        if self.max_runs is None:
            self.max_runs = 2 * self.n_demos
        if self.max_runs < self.n_demos:
            raise ValueError(f"--max-runs ({self.max_runs}) must be >= --n-demos ({self.n_demos})")
        if self.expand_batch < 1:
            raise ValueError(f"--expand-batch must be >= 1, got {self.expand_batch}")
        if self.workers < 1:
            raise ValueError(f"--workers must be >= 1, got {self.workers}")
        check_exploration_options(task, p_g=self.p_g, goal_connect=self.goal_connect,
                                  expand_batch=self.expand_batch, hindsight=self.hindsight,
                                  goal_at_rest=self.goal_at_rest, goal_subspace=self.goal_subspace,
                                  goal_lookahead=self.goal_lookahead, goal_tries=self.goal_tries)
        if self.out is None:
            name = self.task.split("/")[-1]
            self.out = f"runs/explore/{name}-seed{self.seed}"

    def identity(self) -> dict[str, Any]:
        """The settings that make runs what they are (a resumed folder must match them)."""
        d = dataclasses.asdict(self)
        # (hindsight relabels the saved trees afterwards: it does not change the runs)
        for k in ("out", "progress", "n_demos", "max_runs", "workers", "backend", "hindsight"):
            d.pop(k)
        for k in ("goal_connect", "goal_at_rest", "goal_lookahead", "goal_tries"):
            if not d[k]:
                d.pop(k)  # so that folders written before the option still resume
        return d


def plot_tree(tree_td: TensorDict, task: Any, path: np.ndarray, out: Path) -> None:
    """The paper's Figure 2: tree edges (green) and the solution (red), first two dims."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    obs = tree_td["observation"].numpy().astype(np.float64)
    parent = tree_td["parent"].numpy()
    norm = task.normalize(obs)[:, :2]
    child = np.arange(1, len(norm))
    segs = np.stack([norm[parent[child]], norm[child]], axis=1)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=120)
    ax.add_collection(LineCollection(segs, colors="tab:green", linewidths=0.5))
    if len(path):
        ax.plot(norm[path, 0], norm[path, 1], color="tab:red", linewidth=1.5, label="solution")
        ax.legend(loc="lower right")
    ax.scatter(norm[0, 0], norm[0, 1], color="k", s=12, zorder=3)
    ax.set_xlim(-1, 1)
    ax.set_ylim(-1, 1)
    ax.set_xlabel(f"{task.state_names[0]} (normalised)")
    ax.set_ylabel(f"{task.state_names[1]} (normalised)")
    ax.set_title(f"{task.id}: {len(norm)} nodes")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def _load_finished(out: Path) -> dict[int, dict[str, Any]]:
    done = {}
    runs_dir = out / "trees"
    if runs_dir.is_dir():
        for d in sorted(runs_dir.glob("run_*")):
            meta = d / "run.json"
            if meta.exists():
                info = json.loads(meta.read_text())
                done[int(info["run"])] = info
    return done


class RunWriter:
    """A run hook (see :class:`~r3l_torchrl.collectors.R3LCollector`): writes each
    finished run to ``out/trees/run_XXX`` atomically, from whichever worker made it.

    Plain data only, so it pickles into worker processes and Ray actors; with Ray on
    several machines ``out`` must be on a filesystem every node shares.
    """

    def __init__(self, out: Path | str, progress: bool = True) -> None:
        self.out, self.progress = Path(out), progress

    def __call__(self, summary: Any, tree: Any, demo: TensorDict | None) -> None:
        info = dataclasses.asdict(summary)
        tree_td = tree.as_tensordict()

        def write(tmp: Path) -> None:
            tree_td.memmap(tmp / "tree")
            if demo is not None:
                demo.memmap(tmp / "demo")
            (tmp / "run.json").write_text(json.dumps(info, indent=2) + "\n")

        atomic_dir(self.out / "trees" / f"run_{summary.run:03d}", write)
        if self.progress:
            state = "solved" if summary.success else "not solved"
            print(f"run {summary.run}: {state} in {summary.timesteps} timesteps, "
                  f"trajectory length {summary.trajectory_length}", file=sys.stderr)


def _relabel_saved_trees(cfg: ExploreConfig, out: Path, runs: list[int]) -> list[TensorDict]:
    """The collector's ``hindsight`` demonstrations, from the saved trees (same draws), into
    ``out/hindsight_demos`` as one flat TensorDict."""
    import gymnasium as gym

    from r3l_torchrl.collectors.hindsight import hindsight_demonstrations, hindsight_rng
    from r3l_torchrl.envs import get_task
    from r3l_torchrl.planning.tree import SearchTree

    task, env = get_task(cfg.task), gym.make(cfg.task).unwrapped
    relabelled = []
    for r in runs:
        tree = SearchTree.from_tensordict(TensorDict.load_memmap(out / "trees" / f"run_{r:03d}" / "tree"))
        relabelled += hindsight_demonstrations(tree, task, cfg.hindsight, hindsight_rng(cfg.seed + r),
                                               relabel_snapshot=env.relabel_snapshot, run=r)
    env.close()
    if relabelled:
        flat = torch.cat(relabelled)
        atomic_dir(out / "hindsight_demos", lambda tmp: flat.memmap(tmp, copy_existing=True))
    return relabelled


def explore(cfg: ExploreConfig) -> dict[str, Any]:
    """Runs ``r3l explore``; returns the summary written to ``summary.json``."""
    from r3l_torchrl.collectors import collect_demonstrations
    from r3l_torchrl.envs import get_task
    from r3l_torchrl.planning import task_success

    t0 = time.perf_counter()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    identity_file = out / "config.json"
    if identity_file.exists():
        previous = json.loads(identity_file.read_text())
        if previous != cfg.identity():
            raise SystemExit(
                f"{out} holds runs made with other settings ({previous}); "
                "use another --out or remove it"
            )
    else:
        write_json(identity_file, cfg.identity())
    task = get_task(cfg.task)
    finished = _load_finished(out)
    solved = sum(info["success"] for info in finished.values())
    pending = [r for r in range(cfg.max_runs) if r not in finished]
    if solved < cfg.n_demos and pending:
        collect_demonstrations(
            cfg.task, n_demos=cfg.n_demos - solved, run_ids=pending, num_workers=cfg.workers,
            backend=cfg.backend, seed=cfg.seed, budget=cfg.budget, p_g=cfg.p_g,
            local_policy=cfg.local_policy, steer_step=cfg.steer_step,
            goal_subspace=cfg.goal_subspace, goal_connect=cfg.goal_connect,
            goal_lookahead=cfg.goal_lookahead, goal_tries=cfg.goal_tries,
            success=task_success(task, cfg.goal_at_rest),
            expand_batch=cfg.expand_batch, expand_device=cfg.expand_device,
            run_hook=RunWriter(out, cfg.progress), progress=cfg.progress)
        finished = _load_finished(out)
    # The first n_demos solved runs (workers may finish a few more runs than needed).
    solved_runs = sorted(r for r, info in finished.items() if info["success"])[:cfg.n_demos]
    demos = {r: TensorDict.load_memmap(out / "trees" / f"run_{r:03d}" / "demo").clone()
             for r in solved_runs}

    if demos:
        flat = torch.cat([demos[k] for k in sorted(demos)])
        atomic_dir(out / "demos", lambda tmp: flat.memmap(tmp, copy_existing=True))
    relabelled = _relabel_saved_trees(cfg, out, sorted(finished)) if cfg.hindsight else []
    first = min(finished) if finished else None
    if first is not None:
        tree_td = TensorDict.load_memmap(out / "trees" / f"run_{first:03d}" / "tree")
        path = demos.get(first)
        node_path = (np.concatenate([path["tree", "parent"][:1].numpy(), path["tree", "node"].numpy()])
                     if path is not None else np.empty(0, dtype=np.int64))
        plot_tree(tree_td, task, node_path, out / "tree.png")
    runs = [finished[k] for k in sorted(finished)]
    summary = {
        "task": cfg.task,
        "config": dataclasses.asdict(cfg),
        "code": code_version(),
        "runs": runs,
        "demos_found": len(demos),
        "demo_steps": int(sum(d.shape[0] for d in demos.values())),
        **({"hindsight_demos_found": len(relabelled)} if cfg.hindsight else {}),
        "wall_seconds": round(time.perf_counter() - t0, 3),
    }
    write_json(out / "summary.json", summary)
    return summary
