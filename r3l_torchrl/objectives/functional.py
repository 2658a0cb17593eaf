"""The maths of TRPO as pure functions: conjugate gradient, Fisher-vector product, line search."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

__all__ = [
    "LineSearchResult",
    "backtracking_line_search",
    "conjugate_gradient",
    "fisher_vector_product",
    "flat_grad",
    "get_flat_params",
    "set_flat_params",
]


def flat_grad(
    output: torch.Tensor,
    params: Sequence[torch.Tensor],
    *,
    create_graph: bool = False,
    retain_graph: bool | None = None,
) -> torch.Tensor:
    """The gradient of a scalar ``output`` with respect to ``params``, as one flat vector."""
    grads = torch.autograd.grad(
        output, list(params), create_graph=create_graph, retain_graph=retain_graph, allow_unused=True
    )
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, params)])


def get_flat_params(params: Sequence[torch.Tensor]) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in params])


def set_flat_params(params: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    """Writes ``flat`` into ``params`` (in place, without autograd)."""
    i = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            p.copy_(flat[i : i + n].view_as(p))
            i += n
    if i != flat.numel():
        raise ValueError(f"flat vector has {flat.numel()} entries, the parameters {i}")


def conjugate_gradient(
    avp: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, *, iters: int = 10, residual_tol: float = 1e-10
) -> torch.Tensor:
    """Solves ``A x = b`` for a symmetric positive-definite ``A`` given only ``v -> A v``.

    Exact after ``n`` iterations for an ``n x n`` system (in exact arithmetic); stops
    early when the squared residual falls below ``residual_tol``.
    """
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr <= residual_tol:
            break
        ap = avp(p)
        alpha = rr / (p @ ap)
        x += alpha * p
        r -= alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def fisher_vector_product(
    kl: torch.Tensor,
    params: Sequence[torch.Tensor],
    vector: torch.Tensor,
    *,
    damping: float = 0.0,
    grad_kl: torch.Tensor | None = None,
) -> torch.Tensor:
    """``(F + damping I) v`` with ``F`` the Hessian of ``kl`` at the current parameters.

    ``kl`` is the mean KL divergence between the (fixed) old policy and the current one,
    whose Hessian at the old parameters is the Fisher information matrix; it is
    computed by differentiating ``grad(kl) . v`` (double backward), never forming ``F``.
    Pass ``grad_kl`` (from ``flat_grad(kl, params, create_graph=True)``) to reuse it
    across products.
    """
    if grad_kl is None:
        grad_kl = flat_grad(kl, params, create_graph=True)
    hv = flat_grad(grad_kl @ vector, params, retain_graph=True)
    return hv + damping * vector


@dataclass
class LineSearchResult:
    """The outcome of :func:`backtracking_line_search`."""

    params: torch.Tensor
    accepted: bool
    step_fraction: float
    improvement: float
    kl: float
    backtracks: int


def backtracking_line_search(
    evaluate: Callable[[torch.Tensor], tuple[float, float]],
    x0: torch.Tensor,
    full_step: torch.Tensor,
    *,
    max_kl: float,
    backtrack_ratio: float = 0.8,
    max_backtracks: int = 15,
) -> LineSearchResult:
    """Shrinks ``full_step`` until it improves the objective and keeps the KL in bounds.

    Args:
        evaluate: ``params -> (improvement, kl)``: the surrogate's improvement over its
            value at ``x0`` (positive is better) and the KL from the policy at ``x0``.
        x0: current parameters.
        full_step: the proposed step (natural gradient scaled to the trust region).
        max_kl: the trust region.
        backtrack_ratio: each retry multiplies the step by this.
        max_backtracks: retries before giving up (then ``x0`` is returned).

    Only a step with ``improvement > 0`` and ``kl <= max_kl`` is accepted.
    """
    if not 0 < backtrack_ratio < 1:
        raise ValueError(f"backtrack_ratio must be in (0, 1), got {backtrack_ratio}")
    fraction = 1.0
    for k in range(max_backtracks + 1):
        candidate = x0 + fraction * full_step
        improvement, kl = evaluate(candidate)
        if improvement > 0 and kl <= max_kl:
            return LineSearchResult(candidate, True, fraction, float(improvement), float(kl), k)
        fraction *= backtrack_ratio
    return LineSearchResult(x0, False, 0.0, 0.0, 0.0, max_backtracks + 1)
