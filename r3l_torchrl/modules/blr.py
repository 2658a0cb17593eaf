"""``BLRModel``: Bayesian linear regression updated online, the local policies' posterior.

The rank-1 update costs O(D^2) with BLAS ``dsymv``/``dger``/``dsyr``; the exact
statistics are accumulated beside it for periodic refreshes (see :class:`BLRModel`).
``benchmarks/explore_speed.py`` measures the update's cost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from scipy.linalg import blas, cho_factor, cho_solve, solve_triangular

__all__ = ["BLRModel"]

_BLOCK = 512  # transitions folded into the exact statistics by one matrix product
#: Rank-1 updates the compiled planner defers and applies to the covariance together
#: (``_lowrank_*``; :func:`r3l_torchrl.planning.kernels.blr_update`).
LOWRANK = 8


class BLRModel:
    """Bayesian linear regression ``y = W^T phi + noise`` (``k`` outputs), updated online.

    The posterior is kept as covariance ``S = A^-1`` and mean ``mu`` and updated by a
    rank-1 (Sherman-Morrison) step per row (:meth:`update`), or a rank-``B`` step per
    batch (:meth:`update_batch`); the exact statistics ``A = alpha I + beta Phi^T Phi``
    and ``b = beta Phi^T Y`` are accumulated too, in blocks, and :meth:`refresh`
    recomputes ``S`` and ``mu`` from them by a Cholesky solve (every ``refresh_every``
    rows; 0: never).

    Args:
        n_features: ``D``, the length of ``phi``.
        n_outputs: ``k``, the length of ``y``.

    Keyword Args:
        prior_precision: ``alpha`` (> 0).
        noise_precision: ``beta`` (> 0).
        refresh_every: rows between exact recomputations (0: never).
    """

    _cov: np.ndarray | None  # the covariance, formed on demand after a batched update (``cov``)

    def __init__(
        self,
        n_features: int,
        n_outputs: int,
        *,
        prior_precision: float,
        noise_precision: float,
        refresh_every: int = 5000,
    ) -> None:
        if prior_precision <= 0 or noise_precision <= 0:
            raise ValueError(f"precisions must be > 0, got prior {prior_precision}, noise {noise_precision}")
        if refresh_every < 0:
            raise ValueError(f"refresh_every must be >= 0, got {refresh_every}")
        self.n_features, self.n_outputs = int(n_features), int(n_outputs)
        self.alpha, self.beta = float(prior_precision), float(noise_precision)
        self.refresh_every = int(refresh_every)
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        d, k = self.n_features, self.n_outputs
        self.cov = np.asfortranarray(np.eye(d) / self.alpha)  # only the upper triangle is kept current
        self.mu = np.zeros((d, k), order="F")
        self._precision = np.asfortranarray(self.alpha * np.eye(d))  # upper triangle kept current
        self._b = np.zeros((d, k))
        self._pending_phi = np.empty((_BLOCK, d))
        self._pending_y = np.empty((_BLOCK, k))
        self._n_pending = 0
        self._factor: Any = None  # Cholesky factor of the precision, when the mean was solved by it
        self.n_updates = 0
        # Updates not yet applied to ``cov``: the covariance is cov - sum_k c_k g_k g_k^T
        # over the first _n_lowrank columns (only the compiled planner defers them).
        self._lowrank_g = np.zeros((d, LOWRANK), order="F")
        self._lowrank_c = np.zeros(LOWRANK)
        self._n_lowrank = 0

    def _apply_lowrank(self) -> None:
        """Applies the deferred updates to ``cov`` (before anything here reads it)."""
        for k in range(self._n_lowrank):
            self.cov = blas.dsyr(-self._lowrank_c[k], self._lowrank_g[:, k], a=self.cov, lower=0, overwrite_a=1)
        self._n_lowrank = 0

    def predictive_var(self, phi: np.ndarray) -> np.ndarray | float:
        """The posterior predictive variance at ``phi`` (one row, or ``[B, D]``)."""
        self._apply_lowrank()
        if phi.ndim == 1:
            return 1.0 / self.beta + phi @ blas.dsymv(1.0, self.cov, phi, lower=0)
        return 1.0 / self.beta + np.einsum("bi,bi->b", phi, blas.dsymm(1.0, self.cov, phi.T).T)

    def update(self, phi: np.ndarray, y: np.ndarray) -> None:
        """Rank-1 posterior update with one row (O(D^2))."""
        self._apply_lowrank()
        g = blas.dsymv(1.0, self.cov, phi, lower=0)  # S phi
        denom = 1.0 / self.beta + phi @ g
        self.mu = blas.dger(1.0, g, (y - phi @ self.mu) / denom, a=self.mu, overwrite_a=1)
        self.cov = blas.dsyr(-1.0 / denom, g, a=self.cov, lower=0, overwrite_a=1)
        self._pending_phi[self._n_pending] = phi
        self._pending_y[self._n_pending] = y
        self._n_pending += 1
        self.n_updates += 1
        if self._n_pending == _BLOCK:
            self._fold_pending()
        if self.refresh_every and self.n_updates % self.refresh_every == 0:
            self.refresh()

    def update_batch(self, phi: np.ndarray, y: np.ndarray) -> None:
        """``B >= 2`` rows at once: equal to ``B`` rank-1 updates.

        Small batches: a rank-``B`` Woodbury update, O(D^2 B): with ``G = S Phi^T`` and
        ``M = I / beta + Phi G``, ``mu += G M^-1 (Y - Phi mu)`` and ``S -= G M^-1 G^T``
        (as ``H H^T``, ``H = G L^-T``, ``M = L L^T``). From ``D / 6`` rows on (about
        2.5 D^2 B > D^3 / 3 flops) the exact posterior is recomputed instead: the rows
        go into the sufficient statistics and the mean is solved by Cholesky; the
        covariance is then formed only when something asks for it.
        """
        self._apply_lowrank()
        n = len(phi)
        if 6 * n >= self.n_features:
            self._add_pending(phi, y)
            self._fold_pending()
            # PyTorch's (MKL's) Cholesky: about 2x scipy's cho_factor at D = 300 here.
            factor, info = torch.linalg.cholesky_ex(torch.from_numpy(self._precision), upper=True)
            if info:
                raise np.linalg.LinAlgError(f"posterior precision not positive definite (minor {int(info)})")
            self.mu = np.asfortranarray(torch.cholesky_solve(torch.from_numpy(self._b), factor, upper=True).numpy())
            self._factor = (factor.numpy(), False)  # scipy's cho_factor format, for cov
            self._cov = None  # formed on demand from the factor
            self.n_updates += n
            return
        g = blas.dsymm(1.0, self.cov, phi.T)  # S Phi^T [D, B], from the upper triangle
        m = np.eye(n) / self.beta + phi @ g
        l_inv = solve_triangular(np.linalg.cholesky(m), np.eye(n), lower=True, check_finite=False)
        h = g @ l_inv.T  # G L^-T (a small inverse and a product: faster than a [D, B] solve)
        resid = l_inv @ (y - phi @ self.mu)  # L^-1 (Y - Phi mu)
        self.mu = np.asfortranarray(self.mu + h @ resid)
        self.cov = blas.dsyrk(-1.0, h, beta=1.0, c=self.cov, lower=0, overwrite_c=1)
        before = self.n_updates
        self._add_pending(phi, y)
        self.n_updates += n
        if self.refresh_every and self.n_updates // self.refresh_every > before // self.refresh_every:
            self.refresh()

    def _add_pending(self, phi: np.ndarray, y: np.ndarray) -> None:
        """Rows for the exact statistics, folded in blocks as :meth:`update` does."""
        i, n = 0, len(phi)
        while i < n:
            take = min(_BLOCK - self._n_pending, n - i)
            rows = slice(self._n_pending, self._n_pending + take)
            self._pending_phi[rows], self._pending_y[rows] = phi[i : i + take], y[i : i + take]
            self._n_pending += take
            i += take
            if self._n_pending == _BLOCK:
                self._fold_pending()

    @property
    def cov(self) -> np.ndarray:
        """The posterior covariance (upper triangle current; see :meth:`covariance`)."""
        if self._cov is None:
            self._cov = np.asfortranarray(cho_solve(self._factor, np.eye(self.n_features)))
        return self._cov

    @cov.setter
    def cov(self, value: np.ndarray) -> None:
        self._cov = value

    def _fold_pending(self) -> None:
        n = self._n_pending
        if n:
            phi, y = self._pending_phi[:n], self._pending_y[:n]
            # Upper triangle only (all that refresh()'s Cholesky reads): half the work.
            self._precision = blas.dsyrk(self.beta, phi, beta=1.0, c=self._precision, trans=1, lower=0, overwrite_c=1)
            self._b += self.beta * phi.T @ y
            self._n_pending = 0

    def refresh(self) -> None:
        """Recomputes the posterior exactly from the accumulated sufficient statistics."""
        self._n_lowrank = 0  # (superseded)
        self._fold_pending()
        factor = cho_factor(self._precision, lower=False)
        self.mu = np.asfortranarray(cho_solve(factor, self._b))
        self.cov = np.asfortranarray(cho_solve(factor, np.eye(self.n_features)))

    def covariance(self) -> np.ndarray:
        """The full (symmetric) posterior covariance."""
        self._apply_lowrank()
        upper = np.triu(self.cov)
        return upper + np.triu(upper, 1).T

    def state_dict(self) -> dict[str, Any]:
        return {
            "cov": np.array(self.cov),
            "mu": self.mu.copy(),
            "precision": self._precision.copy(),
            "b": self._b.copy(),
            "pending_phi": self._pending_phi[: self._n_pending].copy(),
            "pending_y": self._pending_y[: self._n_pending].copy(),
            "n_updates": self.n_updates,
            "lowrank_g": self._lowrank_g[:, : self._n_lowrank].copy(),
            "lowrank_c": self._lowrank_c[: self._n_lowrank].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if np.shape(state["mu"]) != self.mu.shape:
            raise ValueError(
                f"the saved posterior mean has shape {np.shape(state['mu'])}, this policy's "
                f"{self.mu.shape}: saved with other features or by another version"
            )
        self.cov = np.asfortranarray(state["cov"])
        self.mu = np.asfortranarray(state["mu"])
        self._precision = np.asfortranarray(state["precision"])
        self._b = np.array(state["b"])
        n = len(state["pending_phi"])
        self._pending_phi[:n] = state["pending_phi"]
        self._pending_y[:n] = state["pending_y"]
        self._n_pending = n
        self.n_updates = int(state["n_updates"])
        lowrank_c = np.asarray(state.get("lowrank_c", np.zeros(0)))
        self._n_lowrank = len(lowrank_c)
        self._lowrank_c[: self._n_lowrank] = lowrank_c
        self._lowrank_g[:, : self._n_lowrank] = np.asarray(state.get("lowrank_g", np.zeros((self.n_features, 0))))
