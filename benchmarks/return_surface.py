"""The paper's Figure 1: why policy gradient random-walks on a flat, sparse return surface.

On sparse MountainCar, a linear policy of two parameters, ``a = theta_0 * position +
theta_1 * velocity`` (clipped to [-1, 1]), with Gaussian exploration noise of a fixed
standard deviation (so the two parameters are all TRPO moves):

* the background: the expected undiscounted return over a grid of the two parameters
  (the paper's ranges, theta_0 in [-1, 2.5], theta_1 in [-230, 100]), by Monte Carlo
  over start states and the policy's noise;
* TRPO (this package's :class:`~r3l_torchrl.objectives.TRPOLoss` and
  :func:`~r3l_torchrl.objectives.trpo_step`, max KL 0.01, the linear feature baseline,
  discount 0.99) for 1000 iterations from 5 seeds, started from Glorot initialisation
  (uniform in +-sqrt(6 / (2 + 1)), the paper's panel a) and from the hand-picked (1, 40)
  (panel b).

The paper does not give the noise level or the batch size: we use a standard deviation
of 0.5 and 10 episodes (up to 2000 steps) per iteration, and rllab's Fisher damping of
1e-5 (``r3l train``'s 0.1 swamps the velocity parameter's curvature here). Episodes are
simulated with the task's own dynamics function on NumPy arrays, all episodes of an
iteration at once.

Writes ``results/return_surface.json`` (grid, trajectories, and the figures that say
what the plot shows: the flat share of the grid, how far each trajectory went and the
return it ended at) and ``results/return_surface_{glorot,handpicked}.png``.

    python benchmarks/return_surface.py             # ~3 min on one core
    python benchmarks/return_surface.py --quick     # coarse grid, 200 iterations
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import numpy as np
import torch
from _common import RESULTS, write_result
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import IndependentNormal, ProbabilisticActor

from r3l_torchrl.envs import get_task
from r3l_torchrl.envs.classic import MountainCarSparseEnv, mountain_car_step
from r3l_torchrl.objectives import LinearFeatureBaseline, TRPOLoss, trpo_step

TASK = get_task("r3l/MountainCarSparse-v0")
STD, GAMMA, HORIZON = 0.5, 0.99, TASK.horizon
# rllab's ConjugateGradientOptimizer (the VIME and R3L authors' TRPO) regularises the Fisher
# by 1e-5; r3l train's 0.1 would swamp the velocity parameter's curvature, E[v^2] / std^2 ~ 1e-4.
DAMPING = 1e-5
HANDPICKED = (1.0, 40.0)
THETA0, THETA1 = (-1.0, 2.5), (-230.0, 100.0)


def episodes(theta: np.ndarray, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """``n`` episodes of the noisy linear policy for each parameter row of ``theta [P, 2]``.

    Returns arrays ``[P * n, T]`` (``valid`` marks the steps before the episode ended).
    """
    theta = np.repeat(np.asarray(theta, dtype=np.float64).reshape(-1, 2), n, axis=0)
    m = len(theta)
    state = np.stack([MountainCarSparseEnv.start_state(rng) for _ in range(m)])
    obs = np.zeros((m, HORIZON, 2))
    act = np.zeros((m, HORIZON))
    rew = np.zeros((m, HORIZON))
    valid = np.zeros((m, HORIZON), dtype=bool)
    terminal = np.zeros((m, HORIZON), dtype=bool)
    alive = np.ones(m, dtype=bool)
    for t in range(HORIZON):
        s32 = state.astype(np.float32).astype(np.float64)  # what the env observes
        obs[:, t] = s32
        a = (theta * s32).sum(1) + STD * rng.standard_normal(m)
        act[:, t] = a
        valid[:, t] = alive
        state = np.where(alive[:, None], mountain_car_step(state, np.clip(a, -1, 1)[:, None]), state)
        goal = TASK.is_goal(state.astype(np.float32).astype(np.float64)) & alive
        rew[:, t] = np.where(alive, TASK.reward(state, goal), 0.0)
        terminal[:, t] = goal
        alive &= ~goal
    return {"observation": obs, "action": act, "reward": rew, "valid": valid, "terminal": terminal}


def expected_return(theta: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    ep = episodes(theta, n, rng)
    return (ep["reward"] * ep["valid"]).sum(1).reshape(-1, n).mean(1)


class LinearGaussian(nn.Module):
    """``loc = theta . observation``, ``scale`` fixed: the paper's two-parameter policy."""

    def __init__(self, theta: tuple[float, float]) -> None:
        super().__init__()
        self.theta = nn.Parameter(torch.tensor(theta, dtype=torch.float64))

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = (observation * self.theta).sum(-1, keepdim=True)
        return loc, torch.full_like(loc, STD)


def make_linear_actor(theta: tuple[float, float]) -> ProbabilisticActor:
    module = TensorDictModule(LinearGaussian(theta), in_keys=["observation"], out_keys=["loc", "scale"])
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=["action"],
        distribution_class=IndependentNormal,
        return_log_prob=True,
        log_prob_key="action_log_prob",
    )


def trpo_trajectory(
    start: tuple[float, float], iterations: int, n_episodes: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """TRPO parameter path ``[iterations + 1, 2]`` from ``start``, and each batch's
    share of episodes that reached the goal ``[iterations]``."""
    rng = np.random.default_rng(seed)
    actor = make_linear_actor(start)
    loss = TRPOLoss(actor)
    baseline = LinearFeatureBaseline()
    theta = actor.module[0].module.theta
    path = [theta.detach().numpy().copy()]
    solved = []
    for _ in range(iterations):
        ep = episodes(theta.detach().numpy(), n_episodes, rng)
        solved.append(float(ep["terminal"].any(1).mean()))
        ret = np.zeros_like(ep["reward"])
        acc = np.zeros(len(ret))
        for t in reversed(range(HORIZON)):  # returns-to-go; no bootstrap at goal or horizon
            acc = ep["reward"][:, t] + GAMMA * acc * ~ep["terminal"][:, t]
            ret[:, t] = acc
        v = ep["valid"]
        obs = torch.as_tensor(ep["observation"][v])
        step = torch.as_tensor(np.nonzero(v)[1], dtype=torch.float64)
        returns = torch.as_tensor(ret[v])
        adv = returns - baseline.predict(obs, step).squeeze(-1).double()
        baseline.fit(obs, step, returns)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        with torch.no_grad():
            loc, scale = actor.module[0].module(obs)
        action = torch.as_tensor(ep["action"][v]).unsqueeze(-1)
        batch = TensorDict(
            {"observation": obs, "action": action, "loc": loc, "scale": scale, "advantage": adv.unsqueeze(-1)},
            batch_size=[len(obs)],
        )
        batch["action_log_prob"] = actor.build_dist_from_params(batch.select("loc", "scale")).log_prob(action)
        trpo_step(loss, batch, max_kl=0.01, damping=DAMPING)
        path.append(theta.detach().numpy().copy())
    return np.stack(path), np.array(solved)


def glorot(seed: int) -> tuple[float, float]:
    bound = math.sqrt(6.0 / (2 + 1))
    return tuple(np.random.default_rng(1000 + seed).uniform(-bound, bound, 2))  # type: ignore[return-value]


def plot(
    grid0: np.ndarray, grid1: np.ndarray, surface: np.ndarray, paths: list[np.ndarray], title: str, out: Any
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=110)
    mesh = ax.pcolormesh(grid0, grid1, surface.T, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="expected return")
    for k, p in enumerate(paths):
        ax.plot(p[:, 0], p[:, 1], color=f"C{k}", linewidth=1.2)
        ax.scatter(p[0, 0], p[0, 1], color=f"C{k}", s=12, zorder=3)
    ax.set_xlim(*THETA0)
    ax.set_ylim(*THETA1)
    ax.set_xlabel("policy parameter 0 (position)")
    ax.set_ylabel("policy parameter 1 (velocity)")
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--iterations", type=int, default=None)
    args = ap.parse_args()
    iters = args.iterations or (200 if args.quick else 1000)
    n0, n1, per_point = (15, 15, 4) if args.quick else (36, 34, 8)
    rng = np.random.default_rng(0)
    grid0, grid1 = np.linspace(*THETA0, n0), np.linspace(*THETA1, n1)
    mesh = np.stack(np.meshgrid(grid0, grid1, indexing="ij"), -1).reshape(-1, 2)
    surface = expected_return(mesh, per_point, rng).reshape(n0, n1)
    flat = surface <= -HORIZON + 1e-9  # every episode failed: no return signal at all

    def along(path: np.ndarray, solved: np.ndarray) -> dict[str, Any]:
        end = tuple(path[-1])
        first = int(np.argmax(solved > 0)) if solved.any() else None  # first batch with a success
        flat_walk = path[: (len(path) if first is None else first + 1)]
        start_ret, end_ret = expected_return(np.array([path[0], end]), 64, np.random.default_rng(1))
        return {
            "start": [round(float(x), 4) for x in path[0]],
            "end": [round(float(x), 4) for x in end],
            "path_length": round(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()), 4),
            "displacement": round(float(np.linalg.norm(path[-1] - path[0])), 4),
            "start_return": round(float(start_ret), 2),
            "end_return": round(float(end_ret), 2),
            "first_iteration_with_a_success": first,
            "path_length_before_it": round(float(np.linalg.norm(np.diff(flat_walk, axis=0), axis=1).sum()), 4),
        }

    panels: dict[str, Any] = {}
    for name, starts in (("glorot", [glorot(s) for s in range(args.seeds)]), ("handpicked", [HANDPICKED] * args.seeds)):
        out = [trpo_trajectory(st, iters, 10, seed=s) for s, st in enumerate(starts)]
        paths = [p for p, _ in out]
        runs = [along(p, solved) for p, solved in out]
        panels[name] = {"runs": runs, "paths": [p[:: max(1, iters // 200)].round(4).tolist() for p in paths]}
        label = "Glorot initialisation" if name == "glorot" else f"hand-picked start {HANDPICKED}"
        plot(grid0, grid1, surface, paths, f"TRPO from {label}", RESULTS / f"return_surface_{name}.png")
        print(name, [(r["end"], r["end_return"]) for r in runs], flush=True)
    g, h = panels["glorot"]["runs"], panels["handpicked"]["runs"]
    figures = {
        "settings": {
            "std": STD,
            "gamma": GAMMA,
            "max_kl": 0.01,
            "cg_damping": DAMPING,
            "episodes_per_iteration": 10,
            "iterations": iters,
            "seeds": args.seeds,
            "grid": [n0, n1],
            "episodes_per_grid_point": per_point,
        },
        "grid": {
            "theta0": grid0.round(4).tolist(),
            "theta1": grid1.round(4).tolist(),
            "expected_return": surface.round(2).tolist(),
        },
        "flat_share_of_grid": round(float(flat.mean()), 3),
        "glorot": panels["glorot"],
        "handpicked": panels["handpicked"],
        "glorot_median_end_return": float(np.median([r["end_return"] for r in g])),
        "handpicked_median_end_return": float(np.median([r["end_return"] for r in h])),
        "handpicked_all_improved": all(r["end_return"] > r["start_return"] for r in h),
    }
    print({k: v for k, v in figures.items() if k not in ("grid", "glorot", "handpicked")})
    print(write_result("return_surface", figures))


if __name__ == "__main__":
    main()
