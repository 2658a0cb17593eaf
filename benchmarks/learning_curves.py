"""The paper's Figure 3: R3L-TRPO vs TRPO (and vs VIME-TRPO; R3L-DDPG vs DDPG) learning curves.

For each task and algorithm, runs ``r3l train`` with and without R3L exploration over
``--seeds`` seeds (``--vime``: also TRPO with VIME's bonus, no R3L), then plots the median
and inter-quartile range of the deterministic evaluation return against timesteps
(exploration timesteps included, the dashed offset), with the mean return of the R3L
demonstrations (orange). Every run is its own folder under ``runs/learning_curves/``
(outside the source tree) and is skipped when already done, or when its summary is in
``results/learning_curves_runs.json`` (each run is added there as it finishes, seeds in
order), so an interrupted benchmark resumes, here or from a clean checkout; the figures and ``learning_curves.json`` are
rewritten from all finished runs, and ``learning_curves.md`` tabulates every stored
entry (``--markdown-only`` rewrites it from the JSON alone; ``--refresh`` also derives
the stored entries' comparisons again from their curves, as every run does, and draws
their figures again).

    python benchmarks/learning_curves.py --tasks r3l/MountainCarSparse-v0 --seeds 10 --budget 2000000
    python benchmarks/learning_curves.py --algos trpo ddpg --budget 300000 --seeds 5 --workers 2
    python benchmarks/learning_curves.py --tasks r3l/MountainCarSparse-v0 --vime --vime-seeds 4 --vime-updates 500
    python benchmarks/learning_curves.py --tasks r3l/ReacherSparse-v0 --budget 1000000 \
        --r3l-config configs/ablations/reacher-trpo-hindsight.toml --label hindsight
    python benchmarks/learning_curves.py --tasks r3l/ReacherSparse-v0 --budget 5000000 \
        --r3l-config configs/reacher-trpo.toml \
        --base-config configs/ablations/reacher-trpo-value.toml --label hindsight-value

``--r3l-config`` runs the R3L variant with other settings than the task's config (the
baseline keeps the task's, so its finished runs are reused); ``--base-config`` does the
same for the baseline; ``--label`` names the runs made with either, the figure and the
JSON entry; ``--base-label`` names the baseline's runs instead, so that a new R3L config
is compared with an earlier label's baseline runs (reused when finished, made with
``--base-config`` when not). ``--variants r3l`` runs (or aggregates) one side only; the
comparison flags then stay ``null``. ``--partial`` prints the comparison over the runs
finished so far; ``--adopt DIR ...`` archives screens made with ``r3l train --out DIR`` as
the command's jobs, after checking that each ran exactly the job's settings.

For the TRPO pair, ``moonshot`` compares R3L's median at half the paper's budget (or at
the runs' own budget, when that is smaller) with the paper's final R3L-TRPO median: the
issue's moonshot.

The paper's medians (read off its plots) are stored beside ours for comparison.
"""

from __future__ import annotations

import argparse
import json
import textwrap
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from _common import RESULTS, atomic_file, config_path, locked, stamp, write_result, write_text

from r3l_torchrl.train.config import ALGOS

if TYPE_CHECKING:
    from r3l_torchrl.train import TrainConfig

OUT = RESULTS / "learning_curves"  # the figures
# Per-seed run folders: outside the source tree; their summaries are archived in
# results/learning_curves_runs.json (a run found there is reused, not rerun).
RUNS = Path(__file__).resolve().parents[1] / "runs" / "learning_curves"
ARCHIVE = RESULTS / "learning_curves_runs.json"
STORED = RESULTS / "learning_curves.json"  # every entry so far (write_result's file)
PAPER = {  # (timestep, median return) points read off the authors' Figure 3
    "r3l/MountainCarSparse-v0": {
        "budget": 2_000_000,
        "r3l-trpo": [[300_000, -70], [2_000_000, -65]],
        "trpo": [[1_650_000, -200], [2_000_000, -105]],
        "vime-trpo": [[500_000, -67]],
    },
    "r3l/PendulumSparse-v0": {
        "budget": 4_000_000,
        "r3l-trpo": [[1_000_000, 0], [4_000_000, 15]],
        "trpo": [[4_000_000, -88]],
        "vime-trpo": [[4_000_000, -93]],
    },
    "r3l/AcrobotSparse-v0": {
        "budget": 5_000_000,
        "r3l-trpo": [[1_000_000, -185], [5_000_000, -155]],
        "trpo": [[5_000_000, -205]],
        "vime-trpo": [[5_000_000, -185]],
    },
    "r3l/CartpoleSwingupSparse-v0": {
        "budget": 10_000_000,
        "r3l-trpo": [[10_000_000, -330]],
        "trpo": [[10_000_000, -355]],
    },
    "r3l/ReacherSparse-v0": {
        "budget": 10_000_000,
        "r3l-trpo": [[2_600_000, -20], [10_000_000, -10]],
        "trpo": [[10_000_000, -50]],
        "vime-trpo": [[10_000_000, -50]],
    },
}


VARIANTS = {"r3l": "r3l-{algo}", "base": "{algo}", "vime": "vime-{algo}"}  # run-folder names


def _name(algo: str, variant: str) -> str:
    return VARIANTS[variant].format(algo=algo)


def _budget_tag(task: str, budget: int) -> str:
    """``-<budget>k`` for a budget other than the paper's, else nothing."""
    return "" if budget == PAPER.get(task, {}).get("budget") else f"-{budget // 1000}k"


def run_dir(task: str, algo: str, variant: str, seed: int, budget: int, label: str = "") -> Path:
    """A run's folder; a budget other than the paper's is in its name (a finished run is
    reused), and so is the label of runs with their own config."""
    label = f"-{label}" if label else ""
    return RUNS / task.split("/")[1] / f"{_name(algo, variant)}{label}{_budget_tag(task, budget)}-seed{seed}"


def entry_key(task: str, algo: str, budget: int, label: str = "") -> str:
    """A pair's key in ``results/learning_curves.json`` (and its figure's name after the
    task): a budget other than the paper's is in it, then the label."""
    return f"{task}|{algo}{_budget_tag(task, budget)}" + (f"-{label}" if label else "")


def archive_key(out: Path) -> str:
    return f"{out.parent.name}/{out.name}"


def archived_runs() -> dict:
    """Every archived run's summary, by archive key (none before the first)."""
    return json.loads(ARCHIVE.read_text())["runs"] if ARCHIVE.exists() else {}


def archive(summaries: dict[str, dict]) -> None:
    """Adds finished runs' summaries (by archive key) to ``results/learning_curves_runs.json``."""
    with locked(ARCHIVE):  # another invocation (the pair's other half) may be adding its runs
        payload = json.loads(ARCHIVE.read_text()) if ARCHIVE.exists() else {"about": "", "runs": {}}
        payload["runs"].update(summaries)
        text = json.dumps(payload, separators=(",", ":"), sort_keys=True) + "\n"
        atomic_file(ARCHIVE, lambda tmp: Path(tmp).write_text(text))


def finished_run(out: Path, archived: dict) -> dict | None:
    """A finished run's summary: from its folder, else from the archive; ``None`` if neither."""
    summary = out / "summary.json"
    return json.loads(summary.read_text()) if summary.exists() else archived.get(archive_key(out))


class Job(NamedTuple):
    """One run a command names: a side of a pair with one seed."""

    task: str
    algo: str
    variant: str
    seed: int
    budget: int
    config: str | None  # the config file, or None for the task's defaults
    vime_updates: int = 5000
    label: str = ""

    @property
    def out(self) -> Path:
        return run_dir(self.task, self.algo, self.variant, self.seed, self.budget, self.label)


def one_run(job: Job) -> dict:
    from r3l_torchrl.train import train

    finished = finished_run(job.out, archived_runs())
    if finished is not None:
        return finished
    return train(job_config(job), resume=(job.out / "checkpoint.pt").exists())


def job_config(job: Job) -> TrainConfig:
    """What ``one_run`` trains for ``job``."""
    from r3l_torchrl.config import load_settings
    from r3l_torchrl.train import TrainConfig

    settings = load_settings(job.config) if job.config else {}  # (extends resolved: configs/ablations/*.toml)
    settings.update(
        task=job.task,
        algo=job.algo,
        seed=job.seed,
        explore=job.variant == "r3l",
        total_timesteps=job.budget,
        out=str(job.out),
        wandb="disabled",
        progress=False,
    )
    if job.variant == "vime":
        settings.update(intrinsic="vime", vime_updates=job.vime_updates)
    return TrainConfig.from_dict(settings)


#: Settings that change where a run writes and what it shows, not what it trains.
UNTRAINED = ("out", "wandb", "progress")


def adopt(jobs: list[Job], folders: list[Path]) -> None:
    """Archives finished runs made outside this script (a screen's ``r3l train --out DIR``)
    as the command's jobs they are: each folder's ``config.json`` must hold what
    ``one_run`` would train for that job, setting by setting (where it writes and shows
    aside), or nothing is archived. A job already finished keeps its run."""
    import dataclasses

    from r3l_torchrl.train.pipeline import load_config

    def settings(cfg: TrainConfig) -> dict:
        return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in UNTRAINED}

    by_identity = {job[:5]: job for job in jobs}
    adopted, archived = {}, archived_runs()
    for folder in folders:
        if not (folder / "summary.json").is_file():
            raise SystemExit(f"--adopt {folder}: no summary.json (not a finished r3l train run)")
        cfg = load_config(folder)  # one line naming the file when it is missing or unreadable
        variant = "vime" if cfg.intrinsic == "vime" else ("r3l" if cfg.explore else "base")
        identity = (cfg.task, cfg.algo, variant, cfg.seed, cfg.total_timesteps)
        job = by_identity.get(identity)
        if job is None:
            raise SystemExit(
                f"--adopt {folder}: this command runs no {_name(cfg.algo, variant)} job on {cfg.task} "
                f"with seed {cfg.seed} and budget {cfg.total_timesteps}"
            )
        ours, theirs = settings(cfg), settings(job_config(job))
        differ = [f"{k} {ours[k]!r} (the job's {theirs[k]!r})" for k in ours if ours[k] != theirs[k]]
        if differ:
            raise SystemExit(f"--adopt {folder}: not the job's settings: {', '.join(differ)}")
        key = archive_key(job.out)
        if key in adopted or finished_run(job.out, archived) is not None:
            print(f"{key}: already finished; {folder} not adopted")
            continue
        adopted[key] = json.loads((folder / "summary.json").read_text())
    archive(adopted)
    for key in adopted:
        print(f"adopted as {key}")


def _curve_stats(summaries: list[dict], grid: np.ndarray) -> dict:
    curves = []
    for s in summaries:
        t, r = np.array(s["eval_curve"], dtype=float).T
        # Before the first evaluation (during exploration) the return is the minimum.
        curves.append(np.interp(grid, t, r, left=np.nan))
    arr = np.array(curves)
    with warnings.catch_warnings():  # grid points before every run's first evaluation are all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        q = np.nanpercentile(arr, [25, 50, 75], axis=0)
    return {"timesteps": grid.tolist(), "q25": q[0].tolist(), "median": q[1].tolist(), "q75": q[2].tolist()}


def _moonshot(task: str, algo: str, r3l_runs: list[dict], budget: int) -> dict | None:
    """R3L-TRPO's median return at half the paper's budget against the paper's final median.

    Each run's evaluation curve is interpolated at the half budget (its last evaluation,
    when that comes a batch or two before it). Runs that stop before the half budget are
    read at their budget: ``reached`` is then ``True`` if the median is already there,
    else ``None`` (not decided). ``None`` where the paper has no R3L-TRPO value.
    """
    paper = PAPER.get(task, {})
    if algo != "trpo" or "r3l-trpo" not in paper or not r3l_runs:
        return None
    half, final = paper["budget"] // 2, paper["r3l-trpo"][-1][1]
    at = min(half, budget)
    returns = [float(np.interp(at, *np.array(s["eval_curve"], dtype=float).T)) for s in r3l_runs]
    median = float(np.median(returns))
    reached = True if median >= final else (False if at == half else None)
    return {
        "timesteps": at,
        "paper_final_r3l_median": final,
        "paper_budget": paper["budget"],
        "r3l_median": round(median, 3),
        "r3l_returns": [round(r, 3) for r in returns],
        "reached": reached,
    }


COMPARISON_KEYS = (
    "r3l_median_above_at_every_point",
    "r3l_q25_above_at_every_point",
    "r3l_median_below_at",
    "r3l_q25_below_at",
    "r3l_median_tied_at",
    "r3l_q25_tied_at",
)


def _compare(grid: np.ndarray, ours: dict | None, theirs: dict | None) -> dict:
    """R3L's curve against another's on the shared grid points (``None``s without both).

    "Above" is strict: R3L beats the baseline at a point only where its value is higher,
    so two curves that both sit at a task's floor (Acrobot's -500) are tied there, not
    "above". The points where R3L is not above are listed, below and tied apart, as
    ``[timestep, R3L, baseline]``.
    """
    if ours is None or theirs is None:
        return dict.fromkeys(COMPARISON_KEYS)
    valid = ~np.isnan(np.array(ours["median"], float)) & ~np.isnan(np.array(theirs["median"], float))
    median = [_points(grid, ours["median"], theirs["median"], valid, op) for op in (np.less, np.equal)]
    q25 = [_points(grid, ours["q25"], theirs["q25"], valid, op) for op in (np.less, np.equal)]
    return dict(
        zip(
            COMPARISON_KEYS,
            (not (median[0] or median[1]), not (q25[0] or q25[1]), median[0], q25[0], median[1], q25[1]),
            strict=True,
        )
    )


def _points(grid: np.ndarray, ours: list, theirs: list, valid: np.ndarray, op: np.ufunc) -> list:
    ours_, theirs_ = np.array(ours, float), np.array(theirs, float)
    return [
        [int(grid[i]), round(float(ours_[i]), 3), round(float(theirs_[i]), 3)]
        for i in np.flatnonzero(valid & op(ours_, theirs_))
    ]


def _refresh(key: str, entry: dict) -> dict:
    """``entry`` with its comparisons derived from its curves: a new entry gets them
    this way, and a stored one again, so entries written by earlier versions of this
    script follow today's definition."""
    algo = key.split("|")[1].split("-")[0]
    curves = entry["curves"]
    ours = curves.get(f"r3l-{algo}")
    grid = np.array(ours["timesteps"]) if ours else None
    entry = {**entry, **_compare(grid, ours, curves.get(algo))}
    if f"vime-{algo}" in curves:
        entry["r3l_median_above_vime_at_every_point"] = _compare(grid, ours, curves[f"vime-{algo}"])[
            "r3l_median_above_at_every_point"
        ]
    return entry


def plot(
    task: str, algo: str, stats: dict, offsets: list[int], demo_return: float | None, path: Path, label: str = ""
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    for name, colour in ((f"r3l-{algo}", "tab:blue"), (f"vime-{algo}", "tab:red"), (algo, "tab:green")):
        if name not in stats:
            continue
        s = stats[name]
        t = np.array(s["timesteps"])
        ax.plot(t, s["median"], color=colour, label=name.upper().replace("R3L-", "R3L-"))
        ax.fill_between(t, s["q25"], s["q75"], color=colour, alpha=0.25)
    if offsets:
        ax.axvline(float(np.median(offsets)), color="k", linestyle="--", linewidth=1)
    if demo_return is not None and "Cartpole" not in task:
        ax.axhline(demo_return, color="tab:orange", linewidth=1, label="R3L demonstrations")
        low, high = ax.get_ylim()  # axhline does not widen the limits: keep the line inside
        pad = 0.05 * (high - low)
        ax.set_ylim(min(low, demo_return - pad), max(high, demo_return + pad))
    ax.set_xlabel("timesteps")
    ax.set_ylabel("undiscounted return")
    # the label on lines of its own: long labels ran past the figure's edge in one line
    title = task + "".join(f"\n{line}" for line in textwrap.wrap(f"R3L: {label}", 60)) if label else task
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _label_of(key: str, entry: dict) -> str:
    """The ``--label`` of a stored entry: its key's name less the algorithm and budget tag."""
    name = key.split("|")[1]
    algo, _, rest = name.partition("-")
    tag = f"{entry['budget'] // 1000}k"
    if rest == tag or rest.startswith(tag + "-"):
        rest = rest[len(tag) + 1 :]
    return rest


def replot(key: str, entry: dict) -> Path:
    """Draws a stored entry's figure again from its curves (``entry["figure"]``)."""
    task, name = key.split("|")
    path = RESULTS / entry["figure"]
    plot(
        task,
        name.split("-")[0],
        entry["curves"],
        entry["exploration_offsets"],
        entry["demo_return"],
        path,
        _label_of(key, entry),
    )
    return path


def _end(stats: dict | None) -> str:
    """A curve's median at its last grid point (the budget), with its quartiles."""
    if stats is None:
        return "-"
    return f"{stats['median'][-1]:.1f} ({stats['q25'][-1]:.1f}, {stats['q75'][-1]:.1f})"


def _flag(entry: dict, stat: str) -> str:
    """A comparison cell (``stat``: median or q25): yes / no, and where not, at how many
    points R3L is below and tied."""
    value = entry.get(f"r3l_{stat}_above_at_every_point")
    if value is not False:
        return {True: "yes", None: "-"}[value]
    where = [
        f"{what} at {len(entry[f'r3l_{stat}_{what}_at'])}"
        for what in ("below", "tied")
        if entry.get(f"r3l_{stat}_{what}_at")
    ]
    return f"no ({', '.join(where)})" if where else "no"


def markdown(figures: dict) -> str:
    """``learning_curves.json``'s entries as one Markdown table, one row per entry.

    Each row: the entry's key, budget and seeds, both sides' median (quartiles) at the
    budget, the paper's final medians (at the paper's budget, which may be longer), the
    two comparison flags and the moonshot (R3L's median at half the paper's budget
    against the paper's final R3L-TRPO median).
    """
    rows = [
        "| entry | budget | seeds | R3L median (q25, q75) at budget | baseline | "
        "paper final: R3L / baseline | R3L median above everywhere | "
        "R3L q25 above everywhere | moonshot |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, entry in sorted(figures.items()):
        name = key.split("|")[1]
        algo = name.split("-")[0]
        curves = entry["curves"]
        paper = entry.get("paper_medians") or {}
        finals = (
            f"{paper['r3l-trpo'][-1][1]} / {paper['trpo'][-1][1]} at {paper['budget'] / 1e6:g}M"
            if "r3l-trpo" in paper
            else "-"
        )
        moon = entry.get("moonshot")
        if moon is None:
            shot = "-"
        else:
            verdict = {True: "reached", False: "not reached", None: "undecided"}[moon["reached"]]
            shot = (
                f"{verdict}: {moon['r3l_median']:.1f} at {moon['timesteps'] / 1e6:g}M "
                f"vs {moon['paper_final_r3l_median']}"
            )
        configs = " / ".join(Path(c).stem for c in (entry.get("r3l_config"), entry.get("base_config")) if c)
        label = f"`{key.replace('|', chr(92) + '|')}`" + (f" ({configs})" if configs else "")
        rows.append(
            f"| {label} | {entry['budget'] / 1e6:g}M | {entry['seeds']} | "
            f"{_end(curves.get(f'r3l-{algo}'))} | {_end(curves.get(algo))} | {finals} | "
            f"{_flag(entry, 'median')} | {_flag(entry, 'q25')} | {shot} |"
        )
    return (
        "Figure 3, every stored pair (`learning_curves.json`; rewritten by each run of "
        "`learning_curves.py`). Medians over seeds of the deterministic evaluation "
        'return; the baseline is the same algorithm without exploration. "Above '
        "everywhere\": strictly higher at every grid point from R3L's first evaluation "
        "on; where not, the points below and tied are counted.\n\n" + "\n".join(rows) + "\n"
    )


def write_markdown(figures: dict) -> Path:
    """Writes ``results/learning_curves.md`` (atomically) from ``figures``."""
    return write_text(RESULTS / "learning_curves.md", markdown(figures))


def _stored_entries() -> dict:
    """The entries of ``learning_curves.json`` (none before the first run), their
    comparisons derived again from their curves."""
    runs = json.loads(STORED.read_text()).get("runs", {}) if STORED.exists() else {}
    return {key: _refresh(key, entry) for key, entry in runs.items()}


def _label(args: argparse.Namespace, variant: str) -> str:
    """The label in the folder names of a side's runs (``--base-label`` for the baseline)."""
    return args.base_label if variant == "base" and args.base_label else args.label


def _jobs(args: argparse.Namespace) -> list[Job]:
    """The runs the command names."""
    jobs = []
    for task in args.tasks:
        budget = args.budget or PAPER[task]["budget"]
        for algo in args.algos:
            config = config_path(task, algo)
            variants = args.variants or ["r3l", "base"] + (["vime"] if args.vime else [])
            variants = [v for v in variants if v != "vime" or algo == "trpo"]
            for variant in variants:
                seeds = args.vime_seeds if variant == "vime" and args.vime_seeds else args.seeds
                own = {"r3l": args.r3l_config, "base": args.base_config}.get(variant)
                cfg = own or config
                for seed in range(seeds):
                    file, label = (str(cfg) if cfg.exists() else None), (_label(args, variant) if own else "")
                    jobs.append(Job(task, algo, variant, seed, budget, file, args.vime_updates, label))
    # Seed by seed, every side of a seed before the next seed: an interrupted grid leaves
    # whole seeds behind it.
    jobs.sort(key=lambda job: job.seed)
    return jobs


def partial(args: argparse.Namespace, jobs: list[Job]) -> None:
    """Prints each pair's comparison over the runs finished so far (archived, or with a
    summary in their folder): the median and lower quartile of both sides at each grid
    point, and whether R3L is above at all of them. Writes nothing."""
    done, archived = {}, archived_runs()
    for job in jobs:
        found = finished_run(job.out, archived)
        if found is not None:
            done[job] = found
    for task in args.tasks:
        budget = args.budget or PAPER[task]["budget"]
        grid = np.linspace(0, budget, args.points)
        for algo in args.algos:
            sides = {
                variant: [s for job, s in done.items() if job[:3] == (task, algo, variant)]
                for variant in ("r3l", "base")
            }
            counts = ", ".join(f"{_name(algo, v)} {len(runs)} of {args.seeds}" for v, runs in sides.items())
            print(f"{entry_key(task, algo, budget, args.label)}: {counts} runs finished")
            if not all(sides.values()):
                continue
            ours, theirs = (_curve_stats(sides[v], grid) for v in ("r3l", "base"))
            print(f"{'timesteps':>10} {'R3L median':>11} {'median':>8} {'R3L q25':>8} {'q25':>8}")
            for t, m, bm, q, bq in zip(grid, ours["median"], theirs["median"], ours["q25"], theirs["q25"], strict=True):
                if not (np.isnan(m) or np.isnan(bm)):
                    print(f"{t:>10.0f} {m:>11.1f} {bm:>8.1f} {q:>8.1f} {bq:>8.1f}")
            flags = _compare(grid, ours, theirs)
            print(
                f"so far: median above at every point {flags['r3l_median_above_at_every_point']}, "
                f"lower quartile {flags['r3l_q25_above_at_every_point']}"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=["r3l/MountainCarSparse-v0", "r3l/PendulumSparse-v0"])
    parser.add_argument("--algos", nargs="*", default=["trpo"], choices=list(ALGOS))
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--budget", type=int, default=None, help="timesteps (default: the paper's)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--points", type=int, default=50, help="timestep grid of the curves")
    parser.add_argument("--vime", action="store_true", help="add VIME-TRPO (TRPO runs only)")
    parser.add_argument("--vime-seeds", type=int, default=None, help="seeds of the VIME-TRPO runs (default --seeds)")
    parser.add_argument(
        "--vime-updates",
        type=int,
        default=5000,
        help="VIME model updates per batch (the authors' 5000 cost ~7 s a batch here)",
    )
    parser.add_argument(
        "--r3l-config", type=Path, default=None, help="config of the R3L runs (default: the task's); needs --label"
    )
    parser.add_argument(
        "--base-config",
        type=Path,
        default=None,
        help="config of the baseline runs (default: the task's); needs --label",
    )
    parser.add_argument(
        "--label", default="", help="names the --r3l-config and --base-config runs, figure and JSON entry"
    )
    parser.add_argument(
        "--base-label",
        default=None,
        help="names the baseline's runs (default --label): an earlier label's "
        "finished runs are reused; needs --base-config, their config",
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=["r3l", "base", "vime"],
        default=None,
        help="which sides to run (default: r3l and base, and vime with --vime)",
    )
    parser.add_argument(
        "--markdown-only",
        action="store_true",
        help="rewrite results/learning_curves.md from the stored JSON; run nothing",
    )
    parser.add_argument(
        "--partial",
        action="store_true",
        help="print each pair's comparison over the runs finished so far; run nothing, write nothing",
    )
    parser.add_argument(
        "--adopt",
        nargs="+",
        type=Path,
        metavar="DIR",
        help="archive these finished run folders (r3l train --out DIR) as the command's jobs "
        "whose settings they ran; run nothing else",
    )
    parser.add_argument(
        "--refresh",
        action="store_true",
        help="derive every stored entry's comparisons again from its curves and "
        "rewrite the JSON, the table and the figures; run nothing",
    )
    args = parser.parse_args()
    if args.markdown_only or args.refresh:
        flag = "--refresh" if args.refresh else "--markdown-only"
        if not STORED.is_file():
            parser.error(f"{flag}: no {STORED} to tabulate")
        entries = _stored_entries()
        if args.refresh:
            print(f"wrote {write_result('learning_curves', {'runs': entries})}")
            for key, entry in sorted(entries.items()):
                replot(key, entry)
            print(f"redrew {len(entries)} figures under {OUT}")
        print(f"wrote {write_markdown(entries)}")
        return
    if bool(args.r3l_config or args.base_config) != bool(args.label):
        parser.error("--label goes with --r3l-config or --base-config (and they with it)")
    for flag, path in (("--r3l-config", args.r3l_config), ("--base-config", args.base_config)):
        if path and not path.is_file():
            parser.error(f"{flag} {path}: no such file")
    if args.base_label is not None and not args.base_config:
        parser.error("--base-label needs --base-config (the config its runs were made with)")
    for flag, label in (("--label", args.label), ("--base-label", args.base_label)):
        if label and not label.replace("-", "").isalnum():
            parser.error(f"{flag} must be letters, digits and '-', got {label!r}")
    jobs = _jobs(args)
    if args.adopt:
        adopt(jobs, args.adopt)
        return
    if args.partial:
        partial(args, jobs)
        return
    results: list[dict] = [{}] * len(jobs)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(one_run, job): i for i, job in enumerate(jobs)}
        for n, done in enumerate(as_completed(futures), 1):
            i = futures[done]
            results[i] = done.result()
            # Every finished run's summary is kept as it finishes (the run folders stay
            # outside the tree), so an interrupted grid resumes from the archive.
            key = archive_key(jobs[i].out)
            archive({key: results[i]})
            print(f"[{n}/{len(jobs)}] {key}: final return {results[i]['final_eval_return']:.1f}", flush=True)
    figures: dict = {}
    for task in args.tasks:
        budget = args.budget or PAPER[task]["budget"]
        grid = np.linspace(0, budget, args.points)
        for algo in args.algos:
            stats, r3l_runs = {}, []
            for variant in VARIANTS:
                name = _name(algo, variant)
                runs = [
                    s
                    for (t, a, v, *_), s in zip(jobs, results, strict=True)
                    if t == task and a == algo and v == variant
                ]
                if not runs:
                    continue
                stats[name] = {
                    **_curve_stats(runs, grid),
                    "final_returns": [s["final_eval_return"] for s in runs],
                    "final_success_rates": [s["final_eval_success_rate"] for s in runs],
                }
                if variant == "vime":
                    stats[name]["vime_updates_per_batch"] = args.vime_updates
                    stats[name]["seeds"] = len(runs)
                if variant == "r3l":
                    r3l_runs = runs
            offsets = [s["explore_timesteps"] for s in r3l_runs]
            demo_returns = [s["exploration"]["demo_return"] for s in r3l_runs if s["exploration"]]
            demo = float(np.mean(demo_returns)) if demo_returns else None
            key = entry_key(task, algo, budget, args.label)
            png = OUT / f"{task.split('/')[1]}-{key.split('|')[1]}.png"
            plot(task, algo, stats, offsets, demo, png, args.label)
            figures[key] = _refresh(
                key,
                {  # + the comparisons, derived from the curves
                    "command": stamp()["command"],
                    "r3l_config": str(args.r3l_config) if args.r3l_config else None,
                    "base_config": str(args.base_config) if args.base_config else None,
                    "base_label": args.base_label,
                    "budget": budget,
                    "seeds": args.seeds,
                    "exploration_offsets": offsets,
                    "demo_return": demo,
                    "curves": stats,
                    "figure": str(png.relative_to(RESULTS)),
                    # Figure 3's values (the issue's table) are for the TRPO pair only
                    "paper_medians": PAPER.get(task, {}) if algo == "trpo" else None,
                    "moonshot": _moonshot(task, algo, r3l_runs, budget),
                },
            )
            finals = ", ".join(f"{name} {np.median(s['final_returns']):.1f}" for name, s in stats.items())
            print(f"{task} {algo}: final medians {finals}" + (f"; offset {np.median(offsets):.0f}" if offsets else ""))
    # Tasks run by earlier invocations stay in the file; this one's replace their own.
    with locked(STORED):
        figures = {**_stored_entries(), **figures}
        path = write_result("learning_curves", {"runs": figures})
        print(f"wrote {path} and {write_markdown(figures)}")


if __name__ == "__main__":
    main()
