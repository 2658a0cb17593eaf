"""The local policy's features: random Fourier features of ``[s, delta]`` (the paper's),
the linear features ``[delta[dims], s, 1]`` of the residual policy, and the closed-form
Bayesian linear regression posterior they are tested against."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

__all__ = ["DeltaFeatures", "RandomFourierFeatures", "blr_posterior"]


_TORCH_TRIG_MIN = 1024  # angles from which PyTorch's cos/sin beat NumPy's (measured)


class RandomFourierFeatures:
    """Random Fourier features of a squared-exponential kernel, for any input size.

    ``phi(x) = sqrt(1/F) [cos(W x), sin(W x)]`` with ``W ~ N(0, 1/lengthscale^2)`` of
    shape ``[F, in_dim]``, so that ``phi(x) . phi(y) ~= exp(-|x - y|^2 / (2 l^2))``.

    Args:
        in_dim: input dimension.
        n_features: output dimension ``2 F`` (even).
        lengthscale: kernel lengthscale.
        seed: seeds ``W`` (an int, or a ``numpy.random.Generator``).
    """

    def __init__(
        self, in_dim: int, n_features: int = 300, lengthscale: float = 0.3, seed: int | np.random.Generator = 0
    ) -> None:
        if in_dim < 1:
            raise ValueError(f"in_dim must be >= 1, got {in_dim}")
        if n_features < 2 or n_features % 2:
            raise ValueError(f"n_features must be a positive even number, got {n_features}")
        if lengthscale <= 0:
            raise ValueError(f"lengthscale must be > 0, got {lengthscale}")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.in_dim, self.n_features, self.lengthscale = in_dim, n_features, lengthscale
        self.W = rng.normal(0.0, 1.0 / lengthscale, size=(n_features // 2, in_dim))
        self._scale = np.sqrt(2.0 / n_features)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``x [..., in_dim] -> phi [..., n_features]``.

        Batches of at least ``_TORCH_TRIG_MIN`` angles take PyTorch's vectorised cos
        and sin (faster there: ``docs/performance.md``; they may differ from NumPy's in
        the last bit), a single input NumPy's (less call overhead).
        """
        z = x @ self.W.T
        if z.size >= _TORCH_TRIG_MIN:
            t = torch.from_numpy(z)
            return torch.cat([torch.cos(t), torch.sin(t)], dim=-1).mul_(self._scale).numpy()
        return self._scale * np.concatenate([np.cos(z), np.sin(z)], axis=-1)

    def state_dict(self) -> dict[str, Any]:
        return {"W": self.W.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["W"].shape != self.W.shape:
            raise ValueError(f"feature matrix shape {state['W'].shape} does not match {self.W.shape}")
        self.W = np.array(state["W"])


class DeltaFeatures:
    """The linear features ``[delta[dims], s, 1]`` of a local policy's input ``x = [s, delta]``.

    Args:
        state_dim: the size of ``s`` (and of ``delta``); ``in_dim`` is twice that.

    Keyword Args:
        dims: the coordinates of ``delta`` used (default: all of them), e.g. a task's
            goal dimensions.
        with_state: also the state ``s`` itself (default False: ``[delta[dims], 1]``).
    """

    def __init__(self, state_dim: int, *, dims: Any = None, with_state: bool = False) -> None:
        if state_dim < 1:
            raise ValueError(f"state_dim must be >= 1, got {state_dim}")
        self.dims = None if dims is None else np.asarray(dims, dtype=np.int64).reshape(-1)
        if self.dims is not None:
            if self.dims.size == 0:
                raise ValueError("dims must name at least one coordinate of delta (None: all)")
            bad = self.dims[(self.dims < 0) | (self.dims >= state_dim)]
            if bad.size:
                raise ValueError(f"dims {bad.tolist()} are outside the {state_dim}-d state")
            if np.unique(self.dims).size != self.dims.size:
                raise ValueError(f"dims {self.dims.tolist()} repeat a coordinate")
        self.with_state = bool(with_state)
        self.state_dim, self.in_dim = state_dim, 2 * state_dim
        n_delta = state_dim if self.dims is None else self.dims.size
        self.n_features = n_delta + (state_dim if self.with_state else 0) + 1

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``x [..., 2 state_dim] -> [delta[dims], (s), 1] [..., n_features]``."""
        delta = x[..., self.state_dim :]
        parts = [delta if self.dims is None else delta[..., self.dims]]
        if self.with_state:
            parts.append(x[..., : self.state_dim])
        return np.concatenate([*parts, np.ones((*delta.shape[:-1], 1))], axis=-1)

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        return None


def blr_posterior(
    features: np.ndarray, targets: np.ndarray, prior_precision: float, noise_precision: float
) -> tuple[np.ndarray, np.ndarray]:
    """The closed-form Bayesian linear regression posterior ``(mean [D, k], cov [D, D])``.

    ``cov = (alpha I + beta Phi^T Phi)^-1``, ``mean = beta cov Phi^T Y``.
    """
    d = features.shape[1]
    precision = prior_precision * np.eye(d) + noise_precision * features.T @ features
    cov = np.linalg.inv(precision)
    return noise_precision * cov @ features.T @ targets, cov
