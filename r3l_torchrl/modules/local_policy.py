"""The R3L local policy ``pi_l``: which action takes state ``s`` by ``delta``.

The paper learns ``pi_l(s, delta) -> a`` online by Bayesian linear regression on random
Fourier features of the normalised input ``x = [s, delta]``, trained on the tree's own
transitions (``x = [s, s' - s]``, target the action applied). Defaults are the paper's:
300 features (150 frequencies, cos and sin) of a squared-exponential kernel with
lengthscale 0.3, prior precision 0.1, noise precision 1.0.

The posterior is kept as covariance ``S = A^-1`` and mean ``mu`` and updated by a
rank-1 (Sherman-Morrison) step per transition, O(D^2) with BLAS ``dsymv``/``dsyr``
(its cost: ``docs/performance.md``). For numerical stability over long runs the exact
precision ``A = alpha I + beta Phi^T Phi`` and ``b = beta Phi^T Y`` are accumulated too
(in blocks, by one matrix product per block) and ``S`` and ``mu`` are recomputed from
them by a Cholesky solve every ``refresh_every`` updates.

Actions (the default ``action_mode="mixed"``, as the authors ran it): the posterior mean,
except a uniform random action with probability ``random_prob`` = 0.2. The random share
keeps the tree growing in directions the regression has not seen (a mean-only policy
repeats its own mistakes, and early on the mean is near 0, i.e. no push at all);
``"mean"`` and ``"sample"`` (a draw from the posterior predictive) are options. The
benchmark ``benchmarks/table1.py`` measures the choice.

:class:`ResidualBLRLocalPolicy` (not the paper's) learns a correction to the action that
brought the tree to the node being extended: ``a = a_node + W^T [delta[dims], s, 1] +
noise``, for position-controlled tasks such as Hand Reach (why, and where it is
measured: ``docs/local_policy.md``). The features are in
:mod:`r3l_torchrl.modules.features`.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np

from r3l_torchrl.modules.blr import BLRModel
from r3l_torchrl.modules.features import DeltaFeatures, RandomFourierFeatures, blr_posterior

__all__ = [
    "BLRLocalPolicy",
    "BLRModel",
    "DeltaFeatures",
    "LocalPolicy",
    "RandomFourierFeatures",
    "RandomLocalPolicy",
    "ResidualBLRLocalPolicy",
    "blr_posterior",
]


class LocalPolicy:
    """What the planner needs of a local policy.

    ``act(s, delta, rng)`` returns an action (in the env's bounds) meant to move the
    normalised state ``s`` by ``delta``; ``update(s, delta, action)`` learns from a
    transition that moved ``s`` by ``delta`` under ``action``. Both take 1-d arrays.

    A policy with ``uses_node_action = True`` is also given ``node_action=``, the
    action that led to the node ``s`` belongs to (``node_actions=`` ``[B, k]`` in the
    batch methods).
    """

    uses_node_action: bool = False

    def act(
        self, state: np.ndarray, delta: np.ndarray, rng: np.random.Generator, *, node_action: np.ndarray | None = None
    ) -> np.ndarray:
        raise NotImplementedError

    def update(
        self, state: np.ndarray, delta: np.ndarray, action: np.ndarray, *, node_action: np.ndarray | None = None
    ) -> None:
        raise NotImplementedError

    def act_batch(
        self,
        states: np.ndarray,
        deltas: np.ndarray,
        rng: np.random.Generator,
        *,
        node_actions: np.ndarray | None = None,
    ) -> np.ndarray:
        """``act`` for ``[B, d]`` states and deltas: ``[B, k]`` actions (a loop by default)."""
        nodes = [None] * len(states) if node_actions is None else node_actions
        return np.stack(
            [
                np.asarray(self.act(s, d, rng, node_action=a), dtype=np.float64).reshape(-1)
                for s, d, a in zip(states, deltas, nodes, strict=True)
            ]
        )

    def update_batch(
        self, states: np.ndarray, deltas: np.ndarray, actions: np.ndarray, *, node_actions: np.ndarray | None = None
    ) -> None:
        """``update`` with ``B`` transitions at once (a loop by default)."""
        nodes = [None] * len(states) if node_actions is None else node_actions
        for s, d, a, n in zip(states, deltas, actions, nodes, strict=True):
            self.update(s, d, a, node_action=n)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        return None


class RandomLocalPolicy(LocalPolicy):
    """Uniformly random actions within the bounds (the paper's "Random pi_l")."""

    def __init__(self, action_low: np.ndarray, action_high: np.ndarray) -> None:
        self.low = np.asarray(action_low, dtype=np.float64)
        self.high = np.asarray(action_high, dtype=np.float64)

    def act(
        self, state: np.ndarray, delta: np.ndarray, rng: np.random.Generator, *, node_action: np.ndarray | None = None
    ) -> np.ndarray:
        return rng.uniform(self.low, self.high)

    def act_batch(
        self,
        states: np.ndarray,
        deltas: np.ndarray,
        rng: np.random.Generator,
        *,
        node_actions: np.ndarray | None = None,
    ) -> np.ndarray:
        return rng.uniform(self.low, self.high, size=(len(states), *self.low.shape))

    def update(
        self, state: np.ndarray, delta: np.ndarray, action: np.ndarray, *, node_action: np.ndarray | None = None
    ) -> None:
        return None

    def update_batch(
        self, states: np.ndarray, deltas: np.ndarray, actions: np.ndarray, *, node_actions: np.ndarray | None = None
    ) -> None:
        return None


ActionMode = Literal["mixed", "mean", "sample"]


class _RegressionPolicy(LocalPolicy):
    """A local policy whose actions come from a :class:`BLRModel` on features of
    ``[s, delta]``: what :class:`BLRLocalPolicy` and :class:`ResidualBLRLocalPolicy` share."""

    def __init__(
        self,
        state_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        features: Any,
        *,
        prior_precision: float,
        noise_precision: float,
        refresh_every: int,
    ) -> None:
        self.low = np.asarray(action_low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(action_high, dtype=np.float64).reshape(-1)
        if self.low.shape != self.high.shape or not np.all(self.high > self.low):
            raise ValueError("action bounds must have equal shapes and high > low")
        if features.in_dim != 2 * state_dim:
            raise ValueError(
                f"features take {features.in_dim}-d inputs, the local policy's [s, delta] has {2 * state_dim}"
            )
        self.state_dim, self.features = state_dim, features
        self.model = BLRModel(
            features.n_features,
            self.low.shape[0],
            prior_precision=prior_precision,
            noise_precision=noise_precision,
            refresh_every=refresh_every,
        )

    @property
    def n_features(self) -> int:
        return self.features.n_features

    @property
    def mu(self) -> np.ndarray:
        """The posterior mean ``W`` ``[D, k]``."""
        return self.model.mu

    @mu.setter
    def mu(self, value: np.ndarray) -> None:
        self.model.mu = value

    @property
    def n_updates(self) -> int:
        return self.model.n_updates

    def covariance(self) -> np.ndarray:
        """The full posterior covariance ``[D, D]``."""
        return self.model.covariance()

    def refresh(self) -> None:
        """Recomputes the posterior exactly (see :meth:`BLRModel.refresh`)."""
        self.model.refresh()

    def reset(self) -> None:
        """Forgets every transition (back to the prior)."""
        self.model.reset()

    def _phi(self, state: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The features of ``[s, delta]``: one input, or ``[B, .]`` batches."""
        return self.features(np.concatenate([state, delta], axis=-1))

    def state_dict(self) -> dict[str, Any]:
        return {**self.features.state_dict(), **self.model.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state)  # (checks the shapes first)
        self.features.load_state_dict(state)


class BLRLocalPolicy(_RegressionPolicy):
    """Bayesian linear regression on random Fourier features, updated after every transition.

    Args:
        state_dim: dimension of the (normalised) state; the input is ``2 * state_dim``.
        action_low: lower action bounds; actions are clipped to them.
        action_high: upper action bounds.

    Keyword Args:
        n_features: random Fourier features (default 300, the paper's).
        lengthscale: kernel lengthscale (default 0.3).
        prior_precision: ``alpha`` (default 0.1).
        noise_precision: ``beta`` (default 1.0).
        action_mode: ``"mixed"`` (mean, random with ``random_prob``), ``"mean"`` or
            ``"sample"`` (posterior predictive draw).
        random_prob: share of uniform random actions in ``"mixed"`` mode (default 0.2).
        refresh_every: updates between exact recomputations of the posterior (0: never).
        seed: seeds the random features.
        features: another feature map of the input ``[s, delta]`` instead of the random
            Fourier features (``in_dim`` ``2 * state_dim``, ``n_features``, a call, and
            ``state_dict`` / ``load_state_dict``), e.g. :class:`DeltaFeatures`;
            ``n_features``, ``lengthscale`` and ``seed`` then go unused.

    Examples:
        >>> import numpy as np
        >>> pi = BLRLocalPolicy(2, np.array([-1.0]), np.array([1.0]), seed=0)
        >>> rng = np.random.default_rng(0)
        >>> for _ in range(200):
        ...     s, a = rng.uniform(-1, 1, 2), rng.uniform(-1, 1, 1)
        ...     pi.update(s, np.array([0.0, 0.05 * a[0]]), a)  # pushing moves velocity
        >>> float(pi.mean(np.zeros(2), np.array([0.0, 0.05]))[0]) > 0.5
        True
    """

    def __init__(
        self,
        state_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        *,
        n_features: int = 300,
        lengthscale: float = 0.3,
        prior_precision: float = 0.1,
        noise_precision: float = 1.0,
        action_mode: ActionMode = "mixed",
        random_prob: float = 0.2,
        refresh_every: int = 5000,
        seed: int = 0,
        features: Any = None,
    ) -> None:
        if action_mode not in ("mixed", "mean", "sample"):
            raise ValueError(f"action_mode must be 'mixed', 'mean' or 'sample', got {action_mode!r}")
        if not 0.0 <= random_prob <= 1.0:
            raise ValueError(f"random_prob must be in [0, 1], got {random_prob}")
        if features is None:
            features = RandomFourierFeatures(2 * state_dim, n_features, lengthscale, seed)
        super().__init__(
            state_dim,
            action_low,
            action_high,
            features,
            prior_precision=prior_precision,
            noise_precision=noise_precision,
            refresh_every=refresh_every,
        )
        self.action_mode, self.random_prob = action_mode, float(random_prob)

    def mean(self, state: np.ndarray, delta: np.ndarray) -> np.ndarray:
        """The posterior mean action (unclipped)."""
        return self._phi(state, delta) @ self.model.mu

    def act(
        self, state: np.ndarray, delta: np.ndarray, rng: np.random.Generator, *, node_action: np.ndarray | None = None
    ) -> np.ndarray:
        if self.action_mode == "mixed" and rng.random() < self.random_prob:
            return rng.uniform(self.low, self.high)
        phi = self._phi(state, delta)
        a = phi @ self.model.mu
        if self.action_mode == "sample":
            var = self.model.predictive_var(phi)
            a = a + np.sqrt(max(var, 0.0)) * rng.standard_normal(a.shape)
        return np.minimum(np.maximum(a, self.low), self.high)  # np.clip's values, faster

    def update(
        self, state: np.ndarray, delta: np.ndarray, action: np.ndarray, *, node_action: np.ndarray | None = None
    ) -> None:
        """Rank-1 posterior update with one transition (O(D^2))."""
        self.model.update(self._phi(state, delta), np.asarray(action, dtype=np.float64).reshape(-1))

    def act_batch(
        self,
        states: np.ndarray,
        deltas: np.ndarray,
        rng: np.random.Generator,
        *,
        node_actions: np.ndarray | None = None,
    ) -> np.ndarray:
        """One feature map and one matrix product for ``B`` actions.

        Row ``i`` is distributed as ``act(states[i], deltas[i], rng)`` (the random
        stream is drawn in another order, so the values differ from a loop's).
        """
        phi = self._phi(states, deltas)
        a = phi @ self.model.mu
        if self.action_mode == "sample":
            var = self.model.predictive_var(phi)
            a = a + np.sqrt(np.maximum(var, 0.0))[:, None] * rng.standard_normal(a.shape)
        a = np.clip(a, self.low, self.high)
        if self.action_mode == "mixed":
            rand = rng.random(len(a)) < self.random_prob
            a[rand] = rng.uniform(self.low, self.high, size=(int(rand.sum()), *self.low.shape))
        return a

    def update_batch(
        self, states: np.ndarray, deltas: np.ndarray, actions: np.ndarray, *, node_actions: np.ndarray | None = None
    ) -> None:
        """``B`` transitions at once: equal to ``B`` rank-1 updates (see :meth:`BLRModel.update_batch`)."""
        n = len(states)
        if n == 0:
            return
        if n == 1:
            self.update(states[0], deltas[0], actions[0])
            return
        self.model.update_batch(self._phi(states, deltas), np.asarray(actions, dtype=np.float64).reshape(n, -1))


class ResidualBLRLocalPolicy(_RegressionPolicy):
    """``a = a_node + W^T [delta[dims], s, 1] + noise``: a learned correction to the node's action.

    ``a_node`` is the action that led to the node extended (the planner passes it:
    ``uses_node_action``). ``W`` is the posterior mean of a :class:`BLRModel` of
    ``a - a_node`` on the transition's ``[(s' - s)[dims], s, 1]``
    (:class:`DeltaFeatures`), updated after every transition. The state term lets the
    regression tell the push of the action apart from the motion the node already has
    (its velocities); without it the motion's variance shrinks the learned push
    (regression dilution). The noise is Gaussian, ``noise_std`` times half the action
    range per dimension; the action is clipped to the bounds. What it is for and how it
    was measured: ``docs/local_policy.md``.

    Args:
        state_dim: dimension of the (normalised) state.
        action_low: lower action bounds.
        action_high: upper action bounds.

    Keyword Args:
        noise_std: exploration noise, a share of half the action range (default 0.1).
        prior_precision: ``alpha`` (default 1.0).
        noise_precision: ``beta`` (default 1.0).
        refresh_every: as :class:`BLRLocalPolicy`'s.
        delta_dims: the coordinates of ``delta`` regressed on (default None: all).
            :func:`~r3l_torchrl.planning.make_local_policy` passes the task's goal
            dimensions (Hand Reach: the fingertips), so that the policy steers what the
            goal is about.
        condition_on_state: include ``s`` in the features (default True; False is the
            first version, ``[delta, 1]``).
        seed: unused (no random features); kept for the factory's signature.

    Without ``node_action`` the node's action is taken as zeros.
    """

    uses_node_action = True

    def __init__(
        self,
        state_dim: int,
        action_low: np.ndarray,
        action_high: np.ndarray,
        *,
        noise_std: float = 0.1,
        prior_precision: float = 1.0,
        noise_precision: float = 1.0,
        refresh_every: int = 5000,
        delta_dims: Any = None,
        condition_on_state: bool = True,
        seed: int = 0,
    ) -> None:
        if not (np.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std must be a finite number >= 0, got {noise_std}")
        features = DeltaFeatures(state_dim, dims=delta_dims, with_state=condition_on_state)
        super().__init__(
            state_dim,
            action_low,
            action_high,
            features,
            prior_precision=prior_precision,
            noise_precision=noise_precision,
            refresh_every=refresh_every,
        )
        self.noise_std = float(noise_std)
        self._noise_scale = self.noise_std * (self.high - self.low) / 2

    def _base(self, node_action: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray:
        if node_action is None:
            return np.zeros(shape)
        base = np.asarray(node_action, dtype=np.float64)
        if base.shape != shape:
            raise ValueError(f"node_action has shape {base.shape}, expected {shape}")
        return base

    def act(
        self, state: np.ndarray, delta: np.ndarray, rng: np.random.Generator, *, node_action: np.ndarray | None = None
    ) -> np.ndarray:
        a = (
            self._base(node_action, self.low.shape)
            + self._phi(state, delta) @ self.model.mu
            + self._noise_scale * rng.standard_normal(self.low.shape)
        )
        return np.minimum(np.maximum(a, self.low), self.high)

    def update(
        self, state: np.ndarray, delta: np.ndarray, action: np.ndarray, *, node_action: np.ndarray | None = None
    ) -> None:
        y = np.asarray(action, dtype=np.float64).reshape(-1)
        self.model.update(self._phi(state, delta), y - self._base(node_action, y.shape))

    def act_batch(
        self,
        states: np.ndarray,
        deltas: np.ndarray,
        rng: np.random.Generator,
        *,
        node_actions: np.ndarray | None = None,
    ) -> np.ndarray:
        shape = (len(states), *self.low.shape)
        a = (
            self._base(node_actions, shape)
            + self._phi(states, deltas) @ self.model.mu
            + self._noise_scale * rng.standard_normal(shape)
        )
        return np.clip(a, self.low, self.high)

    def update_batch(
        self, states: np.ndarray, deltas: np.ndarray, actions: np.ndarray, *, node_actions: np.ndarray | None = None
    ) -> None:
        n = len(states)
        if n == 0:
            return
        y = np.asarray(actions, dtype=np.float64).reshape(n, -1) - self._base(node_actions, (n, self.low.shape[0]))
        if n == 1:
            self.model.update(self._phi(states[0], deltas[0]), y[0])
            return
        self.model.update_batch(self._phi(states, deltas), y)
