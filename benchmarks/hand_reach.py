"""Hand Reach: the residual local policy and ``goal_tries`` against the paper's planner.

Goal bias 0.05, the same seeds for every setting in one run (default seeds 0-9, budget
20k timesteps): the paper's planner and pi_l; with ``goal_subspace`` and ``goal_tries``
the paper's pi_l, random actions, :class:`r3l_torchrl.modules.ResidualBLRLocalPolicy`
and that policy's first version (features ``[delta, 1]`` of every delta coordinate, no
state: what the state and the goal coordinates add); and the residual policy with
``goal_subspace`` alone (what ``goal_tries`` adds).
Reports each setting's success rate, mean timesteps (failures at the budget) with their
standard error, and median. Writes ``benchmarks/results/hand_reach.json``.

    python benchmarks/hand_reach.py
    python benchmarks/hand_reach.py --seeds 20 --budget 50000 --tries 3 10
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

from _common import write_result
from goal_connect import check_seeds, seeded_parser, seeded_row

from r3l_torchrl.planning import DEFAULT_STEER_STEP

TASK = "r3l/HandReachSparse-v0"
#: The residual policy's first version (session 17): features [delta, 1] over all of
#: the delta's coordinates, no state.
FIRST_VERSION = {"condition_on_state": False, "delta_dims": None}


def main() -> None:
    parser = seeded_parser(__doc__, [TASK])
    parser.set_defaults(budget=20_000)
    parser.add_argument(
        "--tries", type=int, nargs="*", default=[10], help="goal_tries values for the goal_subspace rows (> 0)"
    )
    args = parser.parse_args()
    if args.tasks != [TASK]:
        parser.error(f"this benchmark is for {TASK} alone")
    if not args.tries or any(k <= 0 for k in args.tries):
        parser.error(f"--tries takes values > 0, got {args.tries}")
    check_seeds(parser, args)
    n = args.seeds or 10
    rows = {}
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        rows["paper"] = {"local_policy": "blr", **seeded_row(pool, TASK, n, args.budget, "paper")}
        rows["residual-subspace"] = {
            "local_policy": "residual",
            "goal_subspace": True,
            **seeded_row(pool, TASK, n, args.budget, "residual", goal_subspace=True, policy="residual"),
        }
        for k in args.tries:
            for policy in ("residual", "random", "blr"):
                rows[f"{policy}-subspace-tries{k}"] = {
                    "local_policy": policy,
                    "goal_subspace": True,
                    "goal_tries": k,
                    **seeded_row(
                        pool,
                        TASK,
                        n,
                        args.budget,
                        f"{policy} tries {k}",
                        goal_subspace=True,
                        goal_tries=k,
                        policy=policy,
                    ),
                }
            rows[f"residual-v1-subspace-tries{k}"] = {
                "local_policy": "residual",
                "local_policy_kwargs": FIRST_VERSION,
                "goal_subspace": True,
                "goal_tries": k,
                **seeded_row(
                    pool,
                    TASK,
                    n,
                    args.budget,
                    f"residual v1 tries {k}",
                    goal_subspace=True,
                    goal_tries=k,
                    policy="residual",
                    policy_kwargs=FIRST_VERSION,
                ),
            }
    path = write_result(
        "hand_reach",
        {"settings": {"p_g": 0.05, "budget": args.budget, "steer_step": DEFAULT_STEER_STEP}, "tasks": {TASK: rows}},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
