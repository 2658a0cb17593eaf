"""Goal-biased samples matched by where nodes head (``goal_lookahead``) against the plain planner.

Learned pi_l, goal bias 0.05, budget 50k, the same seeds for every setting in one run:
the paper's planner, ``goal_subspace`` alone (nearest node and steering in the goal
dimensions for goal-biased samples), and ``goal_subspace`` with each ``goal_lookahead``
``L`` (nodes indexed at ``s + L (s - s_parent)`` in the goal dimensions; see
:class:`r3l_torchrl.planning.R3LPlanner`). Reports mean timesteps with their standard
error, the median, and each setting's mean over the paper planner's. Reacher gets 200
seeds (its cells' standard deviation is about their mean). Writes
``benchmarks/results/goal_lookahead.json``.

    python benchmarks/goal_lookahead.py
    python benchmarks/goal_lookahead.py --tasks r3l/ReacherSparse-v0 --lookahead 0.5 1 2
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import numpy as np
from goal_connect import DEFAULT_SEEDS, TASKS, check_seeds, seeded_parser, seeded_row, write_seeded


def main() -> None:
    parser = seeded_parser(__doc__, [*TASKS, "r3l/FetchReachSparse-v0"])
    parser.add_argument(
        "--lookahead",
        type=float,
        nargs="*",
        default=[1.0],
        help="goal_lookahead values to run with goal_subspace (> 0)",
    )
    args = parser.parse_args()
    if not all(np.isfinite(v) and v > 0 for v in args.lookahead):
        parser.error(
            f"--lookahead takes finite values > 0 (0 is goal_subspace alone, always run), got {args.lookahead}"
        )
    check_seeds(parser, args)
    out = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for task_id in args.tasks:
            n = args.seeds or DEFAULT_SEEDS.get(task_id, 20)
            rows = {
                "paper": seeded_row(pool, task_id, n, args.budget, "paper"),
                "subspace": seeded_row(pool, task_id, n, args.budget, "subspace", goal_subspace=True),
            }
            for v in args.lookahead:
                rows[f"subspace-la{v:g}"] = seeded_row(
                    pool, task_id, n, args.budget, f"lookahead {v:g}", goal_subspace=True, goal_lookahead=v
                )
            for row in rows.values():
                row["mean_over_paper"] = round(row["timesteps_mean"] / rows["paper"]["timesteps_mean"], 3)
            out[task_id] = rows
    write_seeded("goal_lookahead", args.budget, out)


if __name__ == "__main__":
    main()
