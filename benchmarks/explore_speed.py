"""Exploration speed: wall time per R3L iteration beside its parts, measured in one run.

* ``us_per_iteration``: per-iteration wall time of a search that never stops at the
  goal (a fresh planner each window), with ``make_planner``'s planner: the compiled one
  (:class:`~r3l_torchrl.planning.compiled.CompiledR3LPlanner`) on the classic tasks,
  the Python loop elsewhere (``planner``). On the classic tasks
  ``python_us_per_iteration`` is the Python loop's (``compiled=False``) in the same
  windows, and ``compiled_speedup`` their ratio. ``per_iteration_over_step_restore``
  divides by the env's own restore-plus-step (``env_throughput``'s limit, re-measured
  here; target on the MuJoCo tasks: at most 2).
* ``parts_us``: what one iteration is made of, each timed alone in the same windows on
  copies of the planner's objects once its tree has grown. The compiled planner's
  parts are its kernel's functions, each called in a compiled loop: ``nearest`` (the
  k-d tree query of a uniform sample), ``featurise`` (300 random Fourier features),
  ``act`` (features and the posterior mean), ``blr_update`` (the rank-1 posterior
  update, deferred updates included), ``fold`` (one row's share of folding 512 rows
  into the exact statistics) and ``step`` (the task's dynamics, goal test and reward).
  ``parts_sum_us`` adds them with ``featurise`` a second time (an iteration featurises
  to act and again to learn), so it is an iteration whose action came from the mean
  (80% of them: the other 20% are uniform draws). The Python planner's parts are
  ``sample``, ``nearest``, ``featurise``, ``act``, ``update`` and ``blr_update``, each
  a Python call, and its ``parts_sum_us`` adds sample, nearest, act, update and the
  env's restore-plus-step; the rest of ``us_per_iteration`` is the loop's bookkeeping.
* ``authors_reference``: the authors' exploration code (ICRA-2021/p2d2,
  R3L_exploration) measured side by side with this project on this machine type, as
  dated figures with their method (not re-measured here; issue 31). This run's ratio to
  them is ``authors_reference_over_ours`` (a comparison across runs: indicative only).
* ``tree_scaling``: per-iteration cost on a 100k-node tree over that on a ~1k-node tree
  (searches that never succeed, so the trees keep growing; timed windows alternate
  between the two trees so that both see the same load). Target at most 1.5.

``--repeats`` windows alternate per task and the medians are kept.

    python benchmarks/explore_speed.py
    python benchmarks/explore_speed.py --quick
"""

from __future__ import annotations

import argparse
import copy
import time

import gymnasium as gym
import numpy as np
from _common import write_result
from env_throughput import step_restore_rate
from numba import njit

import r3l_torchrl
from r3l_torchrl.envs import get_task
from r3l_torchrl.planning import MinReturn, R3LPlanner, make_planner
from r3l_torchrl.planning import kernels as K
from r3l_torchrl.planning.compiled import CompiledR3LPlanner
from r3l_torchrl.planning.kdtree import KD_ROOT, kd_nearest

NEVER = MinReturn(float("inf"))

#: The authors' code, measured side by side with this project (issue 31's table).
AUTHORS_REFERENCE = {
    "date": "2026-12-17",
    "method": "the authors' R3L_exploration (ICRA-2021/p2d2), patched only for today's NumPy and without "
    "mujoco-py, and this project, each pinned to one core with one BLAS thread, goal success off "
    "so both run exactly N iterations, 5 alternating windows of fresh processes, only the loop "
    "timed; medians over trees of up to ~3k nodes (Acrobot: 10k iterations)",
    "ms_per_iteration": {
        "r3l/MountainCarSparse-v0": 0.872,
        "r3l/PendulumSparse-v0": 0.981,
        "r3l/AcrobotSparse-v0": 1.071,
    },
    "this_project_ms_per_iteration_then": {
        "r3l/MountainCarSparse-v0": 0.197,
        "r3l/PendulumSparse-v0": 0.210,
        "r3l/AcrobotSparse-v0": 0.275,
    },
}


def _planner(task_id: str, seed: int = 0, success=None, compiled: bool = True) -> R3LPlanner:
    planner = make_planner(
        gym.make(task_id).unwrapped, get_task(task_id), seed=seed, success=success, compiled=compiled
    )
    planner.start(seed=seed)
    return planner


def per_iteration_us(task_id: str, iterations: int, compiled: bool = True) -> float:
    """Mean wall time per iteration of a search that does not stop at the goal."""
    planner = _planner(task_id, success=NEVER, compiled=compiled)
    planner.run(min(200, iterations))  # warm-up
    t = time.perf_counter()
    done = planner.run(iterations)
    return (time.perf_counter() - t) / done * 1e6


def _timed(call, n: int) -> float:
    """Microseconds per call of ``call(i)`` over ``n`` calls."""
    t = time.perf_counter()
    for i in range(n):
        call(i)
    return (time.perf_counter() - t) / n * 1e6


def parts_us(task_id: str, nodes: int, n: int) -> dict[str, float]:
    """Each part of an iteration timed alone, on copies of a planner's objects at ``nodes`` nodes."""
    planner = _planner(task_id, success=NEVER)
    planner.run(nodes)
    rng = np.random.default_rng(0)
    d = planner.task.state_dim
    picks = rng.integers(0, len(planner.tree), size=n)
    states = planner.task.normalize(planner.tree.observation[picks].astype(np.float64))  # the planner's space
    deltas = rng.uniform(-1, 1, (n, d)) * 0.3 / np.sqrt(d)
    x = np.concatenate([states, deltas], axis=-1)
    queries = rng.uniform(-1, 1, (n, d))
    sampler, index = copy.deepcopy(planner.sampler), copy.deepcopy(planner.index)
    policy = copy.deepcopy(planner.local_policy)
    actions = np.stack([policy.act(states[i], deltas[i], rng) for i in range(n)]).astype(np.float64)
    phis = policy.features(x)
    sample_rng = np.random.default_rng(1)
    return {
        "sample": _timed(lambda i: sampler.sample(sample_rng), n),
        "nearest": _timed(lambda i: index.nearest(queries[i]), n),
        "featurise": _timed(lambda i: policy.features(x[i]), n),
        "act": _timed(lambda i: policy.act(states[i], deltas[i], rng), n),
        "update": _timed(lambda i: policy.update(states[i], deltas[i], actions[i]), n),
        "blr_update": _timed(lambda i: policy.model.update(phis[i], actions[i]), n),
    }


@njit(cache=True)
def _nearest_loop(points, items, left, right, split, lo, hi, root, queries, stack, bounds):
    total = 0
    for i in range(queries.shape[0]):
        total += kd_nearest(points, items, left, right, split, lo, hi, root, queries[i], stack, bounds)
    return total


@njit(cache=True)
def _features_loop(x, w, scale, phi):
    for i in range(x.shape[0]):
        K.features(x[i], w, scale, phi)


@njit(cache=True)
def _act_loop(x, w, scale, phi, mu, out):
    for i in range(x.shape[0]):
        K.features(x[i], w, scale, phi)
        for c in range(mu.shape[1]):
            total = 0.0
            for j in range(phi.shape[0]):
                total += phi[j] * mu[j, c]
            out[i, c] = total


@njit(cache=True)
def _update_loop(phis, ys, cov, mu, beta, g, lr_g, lr_c, n_lr):
    for i in range(phis.shape[0]):
        n_lr = K.blr_update(cov, mu, phis[i], ys[i], beta, g, lr_g, lr_c, n_lr)
    return n_lr


@njit(cache=True)
def _step_loop(kind, states, actions, out):
    hits = 0
    for i in range(states.shape[0]):
        K.task_step(kind, states[i], actions[i], out)
        hits += K.task_outcome(kind, out)[0]
    return hits


def _compiled_timed(call, n: int) -> float:
    """Microseconds per item of ``call()``, which runs a compiled loop over ``n`` items (compiled first)."""
    call()
    t = time.perf_counter()
    call()
    return (time.perf_counter() - t) / n * 1e6


def compiled_parts_us(task_id: str, nodes: int, n: int) -> dict[str, float]:
    """The compiled planner's parts, each its kernel function in a compiled loop, on copies of a
    planner's objects at ``nodes`` nodes."""
    planner = _planner(task_id, success=NEVER)
    assert isinstance(planner, CompiledR3LPlanner)
    planner.run(nodes)
    rng = np.random.default_rng(0)
    d = planner.task.state_dim
    picks = rng.integers(0, len(planner.tree), size=n)
    states = planner.task.normalize(planner.tree.observation[picks].astype(np.float64))
    deltas = rng.uniform(-1, 1, (n, d)) * 0.3 / np.sqrt(d)
    x = np.ascontiguousarray(np.concatenate([states, deltas], axis=-1))
    queries = rng.uniform(-1, 1, (n, d))
    index = copy.deepcopy(planner.index)
    pi = planner.local_policy
    model = copy.deepcopy(pi.model)
    w, scale = np.ascontiguousarray(pi.features.W), float(pi.features._scale)
    phi, g = np.empty(pi.n_features), np.empty(pi.n_features)
    phis = pi.features(x)
    ys = rng.uniform(pi.low, pi.high, (n, len(pi.low)))
    acts = np.empty((n, len(pi.low)))
    sims = np.ascontiguousarray(planner.tree.snapshot[picks, 2:])
    actions = rng.uniform(-1, 1, n)
    out = np.empty(d)
    root = int(index._state[KD_ROOT])
    fold_model = copy.deepcopy(pi.model)
    fold_rows = min(n, fold_model._pending_phi.shape[0])

    def fold() -> None:
        fold_model._pending_phi[:fold_rows] = phis[:fold_rows]
        fold_model._pending_y[:fold_rows] = ys[:fold_rows]
        fold_model._n_pending = fold_rows
        fold_model._fold_pending()

    return {
        "nearest": _compiled_timed(
            lambda: _nearest_loop(
                index._points,
                index._items,
                index._left,
                index._right,
                index._split,
                index._lo,
                index._hi,
                root,
                queries,
                index._stack,
                index._bounds,
            ),
            n,
        ),
        "featurise": _compiled_timed(lambda: _features_loop(x, w, scale, phi), n),
        "act": _compiled_timed(lambda: _act_loop(x, w, scale, phi, model.mu, acts), n),
        "blr_update": _compiled_timed(
            lambda: _update_loop(phis, ys, model.cov, model.mu, model.beta, g, model._lowrank_g, model._lowrank_c, 0), n
        ),
        "fold": _compiled_timed(fold, fold_rows),
        "step": _compiled_timed(lambda: _step_loop(planner._kind, sims, actions, out), n),
    }


def tree_scaling(task_id: str, big: int, window: int, rounds: int = 7) -> dict:
    """Per-iteration cost on a ``big``-node tree over that on a ~1k-node tree.

    Both trees are grown first; then timed windows alternate between them, so that
    both see the same machine load, and the medians are compared.
    """
    small_p, big_p = _planner(task_id, success=NEVER), _planner(task_id, success=NEVER, seed=1)
    small_p.run(1000)
    big_p.run(big)
    times: dict[str, list[float]] = {"small": [], "big": []}
    for _ in range(rounds):
        for name, planner in (("small", small_p), ("big", big_p)):
            t = time.perf_counter()
            planner.run(window)
            times[name].append((time.perf_counter() - t) / window * 1e6)
    small_us, big_us = float(np.median(times["small"])), float(np.median(times["big"]))
    return {
        "task": task_id,
        "nodes_small": len(small_p.tree),
        "nodes_big": len(big_p.tree),
        "us_per_iteration_small": round(small_us, 2),
        "us_per_iteration_big": round(big_us, 2),
        "ratio": round(big_us / small_us, 3),
        "windows": {k: [round(x, 1) for x in v] for k, v in times.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="*", default=list(r3l_torchrl.TASK_IDS))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=3, help="alternating windows per task (medians kept)")
    args = parser.parse_args()
    rows = {}
    for task_id in args.tasks:
        heavy = "Fetch" in task_id or "Hand" in task_id
        n = (300 if heavy else 3000) if args.quick else (1500 if heavy else 20_000)
        compiled = isinstance(_planner(task_id), CompiledR3LPlanner)
        its, pys, srs, parts = [], [], [], []
        for _ in range(args.repeats):  # alternating windows: the machine's speed drifts
            its.append(per_iteration_us(task_id, n))
            if compiled:
                pys.append(per_iteration_us(task_id, min(n, 5000), compiled=False))
            srs.append(1e6 / step_restore_rate(task_id, n))
            parts.append(
                compiled_parts_us(task_id, min(n, 5000), min(n, 2000))
                if compiled
                else parts_us(task_id, min(n, 5000), min(n, 2000))
            )
        it_us, sr_us = float(np.median(its)), float(np.median(srs))
        part = {k: round(float(np.median([p[k] for p in parts])), 2) for k in parts[0]}
        if compiled:
            parts_sum = sum(part.values()) + part["featurise"]
        else:
            parts_sum = sum(part[k] for k in ("sample", "nearest", "act", "update")) + sr_us
        rows[task_id] = {
            "planner": "compiled" if compiled else "python",
            "iterations": n,
            "windows_us_per_iteration": [round(x, 1) for x in its],
            "us_per_iteration": round(it_us, 2),
            "step_restore_us": round(sr_us, 2),
            "per_iteration_over_step_restore": round(it_us / sr_us, 3),
            "parts_us": part,
            "parts_sum_us": round(parts_sum, 2),
            "parts_tree_nodes": min(n, 5000),
        }
        if compiled:
            py_us = float(np.median(pys))
            rows[task_id].update(
                {
                    "python_us_per_iteration": round(py_us, 2),
                    "python_windows_us_per_iteration": [round(x, 1) for x in pys],
                    "python_iterations": min(n, 5000),
                    "compiled_speedup": round(py_us / it_us, 2),
                }
            )
        ref = AUTHORS_REFERENCE["ms_per_iteration"].get(task_id)
        if ref is not None:
            rows[task_id]["authors_reference_over_ours"] = round(ref * 1e3 / it_us, 2)
        extra = f"  python loop {rows[task_id]['python_us_per_iteration']:.1f} us" if compiled else ""
        print(
            f"{task_id:32s} {it_us:8.1f} us/iter{extra}  step+restore {sr_us:7.1f} us  "
            f"parts {part} (sum {rows[task_id]['parts_sum_us']})"
        )
    big = 20_000 if args.quick else 100_000
    scaling = [tree_scaling(t, big, 300) for t in ("r3l/PendulumSparse-v0", "r3l/ReacherSparse-v0")]
    for s in scaling:
        print(
            f"{s['task']:32s} {s['nodes_small']} nodes {s['us_per_iteration_small']} us, "
            f"{s['nodes_big']} nodes {s['us_per_iteration_big']} us, ratio {s['ratio']}"
        )
    path = write_result(
        "explore_speed",
        {"tasks": rows, "tree_scaling": scaling, "authors_reference": AUTHORS_REFERENCE, "quick": args.quick},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
