"""Numba kernels of the compiled planner (:mod:`r3l_torchrl.planning.compiled`).

Everything one iteration of :class:`~r3l_torchrl.planning.R3LPlanner` does on a
classic-control task, written as loops that numba compiles: the goal-biased sample,
an incremental k-d tree's nearest-node query (:mod:`r3l_torchrl.planning.kdtree`),
the random Fourier features, the local policy's action and its rank-1 posterior
update, and the task's dynamics, goal test and reward. The functions fill arrays they
are given; nothing is allocated per iteration (:func:`grow` makes its scratch once a
call, a k-d tree rebuild its own).

The dynamics are the equations of :mod:`r3l_torchrl.envs.classic`, one state at a time,
in the same operations in the same order: the tests check that every step is the same
bits as the env's, so that a demonstration found here replays exactly in the env.

Importing this module imports numba; compiled code is cached beside it
(``cache=True``), so only the first process on a machine pays the compilation.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math

import llvmlite.binding as llvm
import numpy as np
from numba import njit, types

from r3l_torchrl.planning.kdtree import KD_N, KD_ROOT, kd_insert, kd_nearest

PI = math.pi

# What :func:`grow` returns.
DONE = 0  # the iterations asked for ran
SOLVED = 1  # the success criterion held for a new node
TREE_FULL = 2  # the tree's (or the index's) arrays are full: grow them and call again
FOLD = 3  # the posterior's block of pending rows is full: fold it and call again
REFRESH = 4  # the posterior is due an exact recomputation: refresh it and call again
NON_FINITE = 5  # the local policy returned a non-finite action

# Slots of the ``counters`` array that :func:`grow` reads and advances: timesteps, tree
# nodes, the node the env stands at (-1: none), the posterior's pending rows and its
# updates, the node that succeeded, whether the posterior is due a refresh, and its
# updates not yet applied to the covariance matrix (:func:`blr_update`).
C_TIMESTEPS, C_NODES, C_ENV_AT, C_PENDING, C_UPDATES, C_SUCCESS, C_REFRESH, C_LOWRANK = range(8)
N_COUNTERS = 8


# Task kinds (the dynamics, goal test and reward :func:`grow` runs).
MOUNTAIN_CAR, PENDULUM, ACROBOT, CARTPOLE = range(4)

# Local policy kinds.
POLICY_RANDOM, POLICY_MIXED, POLICY_MEAN = range(3)


# --------------------------------------------------------------------------- dynamics
# Python's ``x**2`` on a float is the C library's ``pow(x, 2.0)``, which differs from
# ``x * x`` in the last bit for about one value in a thousand. Numba (LLVM) turns
# ``pow(x, 2.0)`` into ``x * x``, so the library's function is called under a name LLVM
# does not know (registered before anything is compiled or loaded from the cache).
llvm.add_symbol("r3l_libm_pow", ctypes.cast(ctypes.CDLL(ctypes.util.find_library("m")).pow, ctypes.c_void_p).value)
_pow = types.ExternalFunction("r3l_libm_pow", types.float64(types.float64, types.float64))


@njit(cache=True)
def _wrap(x):
    return (x + PI) % (2 * PI) - PI


@njit(cache=True)
def _clip(x, low, high):
    return min(max(x, low), high)


@njit(cache=True)
def mountain_car_step(s, a, out):
    pos, vel = s[0], s[1]
    force = _clip(a, -1.0, 1.0)
    vel = _clip(vel + force * 0.0015 - 0.0025 * math.cos(3.0 * pos), -0.07, 0.07)
    pos = _clip(pos + vel, -1.2, 0.6)
    if (pos == -1.2) & (vel < 0):
        vel = vel * 0.0
    out[0], out[1] = pos, vel


@njit(cache=True)
def pendulum_step(s, a, out):
    th, thdot = s[0], s[1]
    u = _clip(a, -2.0, 2.0)
    thdot = _clip(thdot + (15.0 * math.sin(th) + 3.0 * u) * 0.05, -8.0, 8.0)
    th = _wrap(th + thdot * 0.05)
    out[0], out[1] = th, thdot


@njit(cache=True)
def _acrobot_dsdt(th1, th2, dth1, dth2, torque):
    m1, m2, l1, lc1, lc2, i1, i2, g = 1.0, 1.0, 1.0, 0.5, 0.5, 1.0, 1.0, 9.8
    d1 = m1 * _pow(lc1, 2.0) + m2 * (_pow(l1, 2.0) + _pow(lc2, 2.0) + 2 * l1 * lc2 * math.cos(th2)) + i1 + i2
    d2 = m2 * (_pow(lc2, 2.0) + l1 * lc2 * math.cos(th2)) + i2
    phi2 = m2 * lc2 * g * math.cos(th1 + th2 - PI / 2.0)
    phi1 = (
        -m2 * l1 * lc2 * _pow(dth2, 2.0) * math.sin(th2)
        - 2 * m2 * l1 * lc2 * dth2 * dth1 * math.sin(th2)
        + (m1 * lc1 + m2 * l1) * g * math.cos(th1 - PI / 2)
        + phi2
    )
    ddth2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * _pow(dth1, 2.0) * math.sin(th2) - phi2) / (
        m2 * _pow(lc2, 2.0) + i2 - _pow(d2, 2.0) / d1
    )
    ddth1 = -(d2 * ddth2 + phi1) / d1
    return dth1, dth2, ddth1, ddth2


@njit(cache=True)
def acrobot_step(s, a, out):
    torque = _clip(a, -1.0, 1.0)
    h = 0.2
    x0, x1, x2, x3 = s[0], s[1], s[2], s[3]
    a0, a1, a2, a3 = _acrobot_dsdt(x0, x1, x2, x3, torque)
    b0, b1, b2, b3 = _acrobot_dsdt(x0 + h / 2.0 * a0, x1 + h / 2.0 * a1, x2 + h / 2.0 * a2, x3 + h / 2.0 * a3, torque)
    c0, c1, c2, c3 = _acrobot_dsdt(x0 + h / 2.0 * b0, x1 + h / 2.0 * b1, x2 + h / 2.0 * b2, x3 + h / 2.0 * b3, torque)
    d0, d1, d2, d3 = _acrobot_dsdt(x0 + h * c0, x1 + h * c1, x2 + h * c2, x3 + h * c3, torque)
    max1, max2 = 4 * PI, 9 * PI
    out[0] = _wrap(x0 + h / 6.0 * (a0 + 2 * b0 + 2 * c0 + d0))
    out[1] = _wrap(x1 + h / 6.0 * (a1 + 2 * b1 + 2 * c1 + d1))
    out[2] = _clip(x2 + h / 6.0 * (a2 + 2 * b2 + 2 * c2 + d2), -max1, max1)
    out[3] = _clip(x3 + h / 6.0 * (a3 + 2 * b3 + 2 * c3 + d3), -max2, max2)


@njit(cache=True)
def cartpole_step(s, a, out):
    g, mp, total, half, force_mag, dt, rail = 9.8, 0.1, 1.0 + 0.1, 0.5, 10.0, 0.01, 3.0
    pml = mp * half
    x, th, xdot, thdot = s[0], s[1], s[2], s[3]
    force = force_mag * _clip(a, -1.0, 1.0)
    cos, sin = math.cos(th), math.sin(th)
    temp = (force + pml * _pow(thdot, 2.0) * sin) / total
    thacc = (g * sin - cos * temp) / (half * (4.0 / 3.0 - mp * _pow(cos, 2.0) / total))
    xacc = temp - pml * thacc * cos / total
    x = x + dt * xdot
    xdot = xdot + dt * xacc
    th = _wrap(th + dt * thdot)
    thdot = thdot + dt * thacc
    x = _clip(x, -rail, rail)
    if ((x >= rail) & (xdot > 0)) | ((x <= -rail) & (xdot < 0)):
        xdot = xdot * 0.0
    out[0], out[1], out[2], out[3] = x, th, xdot, thdot


@njit(cache=True)
def task_step(kind, s, a, out):
    """One step of task ``kind`` from the ``float64`` state ``s`` with the scalar action ``a``."""
    if kind == MOUNTAIN_CAR:
        mountain_car_step(s, a, out)
    elif kind == PENDULUM:
        pendulum_step(s, a, out)
    elif kind == ACROBOT:
        acrobot_step(s, a, out)
    else:
        cartpole_step(s, a, out)


@njit(cache=True)
def task_outcome(kind, s):
    """``(in_goal, reward)`` of the state ``s`` (``float64`` of the ``float32`` observation)."""
    if kind == MOUNTAIN_CAR:
        return s[0] >= 0.45, -1.0
    if kind == PENDULUM:
        c = math.cos(s[0])
        return c > 0.99, c if c > 0.99 else -1.0
    if kind == ACROBOT:
        return -math.cos(s[0]) - math.cos(s[0] + s[1]) > 1.9, -1.0
    c = math.cos(s[1])
    return c > 0.9, c if c > 0.9 else -1.0


# --------------------------------------------------------------------------- the posterior
@njit(cache=True)
def features(x, w, scale, phi):
    """``phi = scale [cos(W x), sin(W x)]`` for one input (``W`` ``[F, in_dim]``)."""
    f_half = w.shape[0]
    for f in range(f_half):
        z = 0.0
        for j in range(x.shape[0]):
            z += x[j] * w[f, j]
        phi[f] = scale * math.cos(z)
        phi[f_half + f] = scale * math.sin(z)


@njit(cache=True, fastmath={"reassoc"})
def _dot(a, b, n):
    """``a[:n] . b[:n]``, summed in whatever order vectorises."""
    total = 0.0
    for i in range(n):
        total += a[i] * b[i]
    return total


@njit(cache=True)
def blr_update(cov, mu, phi, y, beta, g, lr_g, lr_c, n_lr):
    """Rank-1 (Sherman-Morrison) update of the posterior with one row; returns the new ``n_lr``.

    The covariance is ``S = cov - sum_k lr_c[k] lr_g[:, k] lr_g[:, k]^T`` over the
    ``n_lr`` updates not yet applied to ``cov`` (its upper triangle, ``BLRModel``'s
    convention): ``g = S phi`` reads ``cov`` once and corrects for them, and every
    ``lr_g.shape[1]`` updates they are applied together in one sweep of ``cov``, so
    the matrix is read and written once per block rather than once per row. ``g`` is
    scratch ``[D]``.
    """
    n = phi.shape[0]
    for i in range(n):
        g[i] = 0.0
    for j in range(n):  # g = cov phi from the upper triangle
        pj = phi[j]
        col = cov[:, j]
        for i in range(j):
            g[i] += col[i] * pj
        g[j] += _dot(col, phi, j) + col[j] * pj
    for k in range(n_lr):
        t = lr_c[k] * _dot(lr_g[:, k], phi, n)
        for i in range(n):
            g[i] -= lr_g[i, k] * t
    denom = 1.0 / beta + _dot(phi, g, n)
    for c in range(mu.shape[1]):
        r = (y[c] - _dot(phi, mu[:, c], n)) / denom
        for i in range(n):
            mu[i, c] += g[i] * r
    for i in range(n):
        lr_g[i, n_lr] = g[i]
    lr_c[n_lr] = 1.0 / denom
    n_lr += 1
    if n_lr == lr_g.shape[1]:
        apply_lowrank(cov, lr_g, lr_c, n_lr)
        n_lr = 0
    return n_lr


@njit(cache=True)
def apply_lowrank(cov, lr_g, lr_c, n_lr):
    """``cov -= sum_k lr_c[k] lr_g[:, k] lr_g[:, k]^T`` on the upper triangle, a column at a time."""
    for j in range(cov.shape[0]):
        col = cov[:, j]
        for k in range(n_lr):
            w = lr_c[k] * lr_g[j, k]
            gk = lr_g[:, k]
            for i in range(j + 1):
                col[i] -= gk[i] * w


# --------------------------------------------------------------------------- the loop
@njit(cache=True)
def grow(
    kind,
    max_iters,
    rng,
    counters,
    # the tree
    t_obs,
    t_snap,
    t_act,
    t_rew,
    t_parent,
    t_ret,
    t_depth,
    t_goal,
    t_term,
    t_trunc,
    norm,
    # the index
    k_points,
    k_items,
    k_left,
    k_right,
    k_split,
    k_lo,
    k_hi,
    kstate,
    depth_factor,
    k_stack,
    k_bounds,
    # the task, the sampler, the steering
    scale,
    offset,
    horizon,
    terminate_at_goal,
    tag,
    p_g,
    goal_dims,
    goal_norm,
    steer_step,
    min_move,
    act_low,
    act_high,
    # the success criterion: in the goal set (at rest in rest_dims), a return reached
    need_goal,
    rest_dims,
    rest_speed,
    min_return,
    min_return_at_end,
    # the local policy: its constants, then its posterior
    policy,
    random_prob,
    pol_low,
    pol_high,
    w,
    feat_scale,
    beta,
    refresh_every,
    cov,
    mu,
    pend_phi,
    pend_y,
    lr_g,
    lr_c,
    # scratch, and the state the env is left in
    env_snap,
):
    """Runs up to ``max_iters`` iterations of the planner; returns why it stopped.

    ``counters`` holds the planner's counts (``C_*``) and ``kstate`` the index's
    (``KD_*``); both are advanced in place, and so are the tree, the index and the
    posterior. Each iteration is one timestep. A return other than :data:`DONE` and
    :data:`SOLVED` asks the caller to act and call again.
    """
    dim, k = norm.shape[1], t_act.shape[1]
    s_rand = np.empty(dim)
    x = np.empty(2 * dim)
    state = np.empty(dim)
    nxt = np.empty(dim)
    obs64 = np.empty(dim)
    s_new = np.empty(dim)
    a64 = np.empty(k)
    a32 = np.empty(k, dtype=np.float32)
    y = np.empty(k)
    n_feat = mu.shape[0]
    phi = np.empty(n_feat)
    g = np.empty(n_feat)
    min_move2 = min_move * min_move
    for _ in range(max_iters):
        n = counters[C_NODES]
        if n == t_obs.shape[0] or kstate[KD_N] == k_points.shape[0]:
            return TREE_FULL
        # 1. s_rand: uniform, the goal dimensions from the goal set with probability p_g
        for j in range(dim):
            s_rand[j] = rng.uniform(-1.0, 1.0)
        if p_g > 0.0 and rng.random() < p_g:
            for j in range(goal_dims.shape[0]):
                s_rand[goal_dims[j]] = goal_norm[j]
        # 2. the nearest expandable node
        near = k_items[
            kd_nearest(
                k_points, k_items, k_left, k_right, k_split, k_lo, k_hi, kstate[KD_ROOT], s_rand, k_stack, k_bounds
            )
        ]
        # 3. the steering delta and the local policy's action
        dist2 = 0.0
        for j in range(dim):
            x[j] = norm[near, j]
            diff = s_rand[j] - norm[near, j]
            x[dim + j] = diff
            dist2 += diff * diff
        if steer_step > 0.0:
            dist = math.sqrt(dist2)
            if dist > 0:
                f = steer_step / dist
                for j in range(dim):
                    x[dim + j] = x[dim + j] * f
        if policy == POLICY_RANDOM or (policy == POLICY_MIXED and rng.random() < random_prob):
            for c in range(k):
                a64[c] = rng.uniform(pol_low[c], pol_high[c])
        else:
            features(x, w, feat_scale, phi)
            for c in range(k):
                v = 0.0
                for i in range(n_feat):
                    v += phi[i] * mu[i, c]
                if not np.isfinite(v):
                    return NON_FINITE
                a64[c] = min(max(v, pol_low[c]), pol_high[c])
        for c in range(k):
            a32[c] = min(max(np.float32(a64[c]), act_low[c]), act_high[c])
        # 4. restore s_near and step (the env's step: clip, dynamics, observe)
        steps = int(t_snap[near, 1]) + 1
        for j in range(dim):
            state[j] = t_snap[near, 2 + j]
        a_env = min(max(np.float64(a32[0]), np.float64(act_low[0])), np.float64(act_high[0]))
        task_step(kind, state, a_env, nxt)
        counters[C_TIMESTEPS] += 1
        env_snap[0], env_snap[1] = tag, steps
        for j in range(dim):
            env_snap[2 + j] = nxt[j]
            obs64[j] = np.float64(np.float32(nxt[j]))
            s_new[j] = obs64[j] * scale[j] + offset[j]
        # 5. a transition that did not move is discarded
        moved2 = 0.0
        for j in range(dim):
            x[dim + j] = s_new[j] - x[j]
            moved2 += x[dim + j] * x[dim + j]
        if moved2 < min_move2:
            counters[C_ENV_AT] = -1
            continue
        stop = DONE
        if policy != POLICY_RANDOM:
            features(x, w, feat_scale, phi)
            for c in range(k):
                y[c] = np.float64(a32[c])
            counters[C_LOWRANK] = blr_update(cov, mu, phi, y, beta, g, lr_g, lr_c, counters[C_LOWRANK])
            p = counters[C_PENDING]
            for i in range(n_feat):
                pend_phi[p, i] = phi[i]
            for c in range(k):
                pend_y[p, c] = y[c]
            counters[C_PENDING] = p + 1
            counters[C_UPDATES] += 1
            if p + 1 == pend_phi.shape[0]:
                stop = FOLD
            if refresh_every > 0 and counters[C_UPDATES] % refresh_every == 0:
                counters[C_REFRESH] = 1
                stop = REFRESH
        in_goal, reward = task_outcome(kind, obs64)
        terminated = in_goal and terminate_at_goal
        truncated = (not terminated) and steps >= horizon
        # the node
        for j in range(dim):
            t_obs[n, j] = np.float32(nxt[j])
            norm[n, j] = s_new[j]
        for j in range(t_snap.shape[1]):
            t_snap[n, j] = env_snap[j]
        for c in range(k):
            t_act[n, c] = a32[c]
        t_rew[n] = reward
        t_parent[n] = near
        t_ret[n] = t_ret[near] + reward
        t_depth[n] = t_depth[near] + 1
        t_goal[n], t_term[n], t_trunc[n] = in_goal, terminated, truncated
        counters[C_NODES] = n + 1
        counters[C_ENV_AT] = n
        if not (terminated or truncated):
            kd_insert(k_points, k_items, k_left, k_right, k_split, k_lo, k_hi, kstate, s_new, n, depth_factor)
        # 6. success
        success = in_goal or not need_goal
        if success:
            for i in range(rest_dims.shape[0]):
                if not abs(t_obs[n, rest_dims[i]]) <= rest_speed:
                    success = False
        if success and not (t_ret[n] >= min_return and (terminated or truncated or not min_return_at_end)):
            success = False
        if success:
            counters[C_SUCCESS] = n
            return SOLVED
        if stop != DONE:
            return stop
    return DONE
