"""Writes the generated tables of ``benchmarks/README.md`` from ``results/*.json``.

Each table sits between ``<!-- generated: NAME -->`` and ``<!-- end: NAME -->``; the
prose around it is written by hand. Rerun after a benchmark has rewritten its JSON
(the test suite runs ``--check``, so a stale table fails CI):

    python benchmarks/report.py            # rewrite the tables
    python benchmarks/report.py --check    # exit 1 naming each stale table
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
README = HERE / "README.md"

NAMES = {
    "r3l/MountainCarSparse-v0": "MountainCar",
    "r3l/PendulumSparse-v0": "Pendulum",
    "r3l/AcrobotSparse-v0": "Acrobot",
    "r3l/CartpoleSwingupSparse-v0": "Cartpole Swingup",
    "r3l/ReacherSparse-v0": "Reacher",
    "r3l/FetchReachSparse-v0": "Fetch Reach",
    "r3l/HandReachSparse-v0": "Hand Reach",
}


def _load(name: str) -> dict:
    return json.loads((RESULTS / f"{name}.json").read_text())


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _source(*names: str) -> str:
    parts = []
    for name in names:
        d = _load(name)
        parts.append(f"`results/{name}.json` (`{d['command']}`, {d['date'][:10]})")
    return "From " + "; ".join(parts) + "."


def table1_glance() -> str:
    """Table 1's targets: goal bias 0.05, learned pi_l, each task's best measured planner options."""
    paper = _load("table1")
    rows = []

    def row(task: str, options: str, cell: dict, mean_key: str = "timesteps_mean") -> None:
        p = paper["paper"].get(task)
        best = f"{min(p['0.05|blr'][2], p['0.05|random'][2]):.0f}" if p else "-"
        runs = cell.get("runs", cell.get("seeds"))
        rows.append([NAMES[task], options, f"{cell[mean_key]:.0f}", f"{cell['success_rate']:.0%} of {runs}", best])

    for task in list(NAMES)[:4]:
        row(task, "(defaults)", paper["cells"][f"{task}|0.05|blr"])
    reacher = _load("table1-subspace-la1-batch32")["cells"]["r3l/ReacherSparse-v0|0.05|blr"]
    row("r3l/ReacherSparse-v0", "`--expand-batch 32 --goal-subspace --goal-lookahead 1`", reacher)
    fetch = _load("goal_lookahead")["tasks"]["r3l/FetchReachSparse-v0"]["subspace"]
    row("r3l/FetchReachSparse-v0", "`--goal-subspace` (`goal_lookahead.py`'s seeds)", fetch)
    hand = _load("table1-subspace-tries10-residual")["cells"]["r3l/HandReachSparse-v0|0.05|residual"]
    row("r3l/HandReachSparse-v0", "`--goal-subspace --goal-tries 10 --local-policy residual`", hand)
    header = ["task", "`python benchmarks/table1.py` options", "mean timesteps", "solved", "paper's better column"]
    return (
        _table(header, rows)
        + "\n\n"
        + _source("table1", "table1-subspace-la1-batch32", "goal_lookahead", "table1-subspace-tries10-residual")
    )


def rl_collection() -> str:
    """RL collection (TRPO's batches, DDPG's steps) against the references measured beside it."""
    d = _load("rl_collection")
    rows = []
    for key, r in d["tasks"].items():
        task, _, variant = key.partition("|")
        ref = "torchrl_gymenv" if "torchrl_gymenv_steps_per_s" in r else "raw_single_env"
        cells = [
            f"{NAMES.get(task, task)}{f' ({variant})' if variant else ''}",
            str(r["num_envs"]),
            f"{r['collection_steps_per_s']:.0f}",
            f"{r[f'{ref}_steps_per_s']:.0f} ({ref.replace('_', ' ')})",
            f"{r[f'ratio_over_{ref}']:.2f}",
        ]
        if "ratio_over_env_rollout" in r:
            cells += [f"{r['ratio_over_env_rollout']:.2f}", f"{r['ddpg_ratio_over_step_loop']:.2f}"]
        else:
            cells += ["-", "-"]
        cells.append(r["date"][:10])
        rows.append(cells)
    header = [
        "task",
        "envs",
        "collector steps/s",
        "reference steps/s",
        "ratio",
        "over env.rollout",
        "DDPG over step loop",
        "measured",
    ]
    return _table(header, rows) + "\n\n" + _source("rl_collection")


def env_throughput() -> str:
    """The simulators' limits: a raw step, step plus restore (the planner's pattern), a TorchRL step."""
    d = _load("env_throughput")
    rows = [
        [
            NAMES.get(t, t),
            f"{r['raw_step_us']:.1f}",
            f"{r['step_restore_us']:.1f}",
            f"{1e6 / r['torchrl_steps_per_s']:.0f}",
        ]
        for t, r in d["tasks"].items()
    ]
    return (
        _table(["task", "raw step, us", "step + restore, us", "TorchRL step, us"], rows)
        + "\n\n"
        + _source("env_throughput")
    )


def ddpg_update() -> str:
    """DDPG's update with the fused soft target update against TorchRL's ``SoftUpdate``."""
    d = _load("ddpg_update")
    rows = [
        [
            f"`{config}`",
            " x ".join(map(str, r["hidden_sizes"])),
            f"{r['torchrl_soft_update_update_us']:.0f}",
            f"{r['fused_soft_update_update_us']:.0f}",
            f"{r['update_speedup']:.2f}",
            f"{r['torchrl_soft_update_target_step_us']:.0f} -> {r['fused_soft_update_target_step_us']:.0f}",
            f"{r['load_average_1min']:.1f}",
            r["date"][:10],
        ]
        for config, r in d["configs"].items()
    ]
    header = [
        "config",
        "networks",
        "update, us (SoftUpdate)",
        "update, us (fused)",
        "ratio",
        "target step, us",
        "load",
        "measured",
    ]
    return _table(header, rows) + "\n\n" + _source("ddpg_update")


COMPILED_PARTS = ("nearest", "featurise", "act", "blr_update", "fold", "step")
PYTHON_PARTS = ("sample", "nearest", "featurise", "act", "update", "blr_update")


def explore_speed() -> str:
    """An exploration iteration beside its parts (compiled and Python planners), and the
    authors' code as a dated reference."""
    d = _load("explore_speed")
    ref = d["authors_reference"]
    compiled, python = [], []
    for task, r in d["tasks"].items():
        p = r["parts_us"]
        if r.get("planner") == "compiled":
            authors = ref["ms_per_iteration"].get(task)
            compiled.append(
                [
                    NAMES.get(task, task),
                    f"{r['us_per_iteration']:.1f}",
                    f"{r['python_us_per_iteration']:.0f} ({r['compiled_speedup']:.1f}x)",
                    *(f"{p[k]:.1f}" for k in COMPILED_PARTS),
                    f"{r['parts_sum_us']:.1f}",
                    f"{authors * 1e3:.0f} ({r['authors_reference_over_ours']:.0f}x)" if authors else "-",
                ]
            )
        else:
            python.append(
                [
                    NAMES.get(task, task),
                    f"{r['us_per_iteration']:.0f}",
                    *(f"{p[k]:.0f}" for k in PYTHON_PARTS),
                    f"{r['step_restore_us']:.0f}",
                    f"{r['parts_sum_us']:.0f}",
                ]
            )
    first = _table(
        [
            "task",
            "us / iteration",
            "Python loop, us (speedup)",
            *(f"{k}, us" for k in COMPILED_PARTS),
            "parts sum, us",
            f"authors, us ({ref['date']}; their / ours)",
        ],
        compiled,
    )
    second = _table(
        ["task", "us / iteration", *(f"{k}, us" for k in PYTHON_PARTS), "restore + step, us", "parts run, us"], python
    )
    return (
        first + "\n\n" + second + "\n\n" + _source("explore_speed") + f" The authors' figures: {ref['method']}; "
        "measured then beside this project's (Python) planner "
        + ", ".join(f"{NAMES[t]} {v * 1e3:.0f} us" for t, v in ref["this_project_ms_per_iteration_then"].items())
        + ", not re-measured by this script."
    )


def _point(median_steps: float | None, median_s: float | None) -> str:
    if median_steps is None:
        return "not by the median"
    wall = "wall-clock not recorded" if median_s is None else f"{median_s / 60:.1f} min"
    return f"{median_steps / 1000:.1f}k, {wall}"


def _ratio(entry: dict, side: str) -> str:
    wall, steps = entry["base_over_r3l_settled_seconds"], entry["base_over_r3l_settled_timesteps"]
    if side == "r3l":
        return ""
    if wall is None:
        return "-" if steps is None else f"- ({steps:.2f}x)"
    return f"{wall:.2f}x ({steps:.2f}x)"


def time_to_result() -> str:
    """Per preset: timesteps and wall-clock until the evaluation return reaches its target."""
    d = _load("time_to_result")
    rows = []
    for key, e in d["entries"].items():
        task, name = key.split("@")[0].split("|")
        for side, label in (("r3l", f"R3L-{e['algo'].upper()}"), ("base", e["algo"].upper())):
            s = e[side]
            rows.append(
                [
                    f"{NAMES.get(task, task)} `{name}`",
                    label,
                    f"{e['target']:g}",
                    f"{s['reached']} / {s['seeds']}",
                    _point(s["first_median_timesteps"], s["first_median_seconds"]),
                    f"{s['settled_count']} / {s['seeds']}",
                    _point(s["settled_median_timesteps"], s["settled_median_seconds"]),
                    f"{s['run_median_seconds'] / 60:.1f} min",
                    _ratio(e, side),
                    e["date"][:10],
                ]
            )
    header = [
        "pair",
        "side",
        "target",
        "reached",
        "first reached (median)",
        "held to the end",
        "held from (median)",
        "run (median)",
        "baseline / R3L, held: wall (timesteps)",
        "measured",
    ]
    commands = "; ".join(f"`{e['command']}`" for e in d["entries"].values())
    return _table(header, rows) + f"\n\nFrom `results/time_to_result.json` ({commands})."


SECTIONS: dict[str, Callable[[], str]] = {
    "table1-glance": table1_glance,
    "rl-collection": rl_collection,
    "ddpg-update": ddpg_update,
    "env-throughput": env_throughput,
    "explore-speed": explore_speed,
    "time-to-result": time_to_result,
}


def render(text: str) -> tuple[str, list[str]]:
    """``text`` with every generated section rewritten, and the names of those that changed."""
    changed = []
    for name, make in SECTIONS.items():
        pattern = re.compile(rf"(<!-- generated: {name} -->\n)(.*?)(\n<!-- end: {name} -->)", re.S)
        match = pattern.search(text)
        if match is None:
            raise SystemExit(f"{README}: no <!-- generated: {name} --> section")
        body = make()
        if match.group(2) != body:
            changed.append(name)
            text = text[: match.start(2)] + body + text[match.end(2) :]
    return text, changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a table is stale")
    args = parser.parse_args()
    text, changed = render(README.read_text())
    if args.check:
        if changed:
            sys.exit(f"{README}: stale tables {changed}; run python benchmarks/report.py")
        return
    README.write_text(text)
    print(f"rewrote {changed or 'nothing'} in {README}")


if __name__ == "__main__":
    main()
