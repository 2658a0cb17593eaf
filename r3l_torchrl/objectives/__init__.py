"""Losses: TRPO (TorchRL has none), its pure maths, and the linear baseline."""

from __future__ import annotations

from r3l_torchrl.objectives.baselines import LinearFeatureBaseline, ValueNetworkBaseline
from r3l_torchrl.objectives.functional import (
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
)
from r3l_torchrl.objectives.trpo import TRPOLoss, trpo_step

__all__ = [
    "LinearFeatureBaseline",
    "TRPOLoss",
    "ValueNetworkBaseline",
    "backtracking_line_search",
    "conjugate_gradient",
    "fisher_vector_product",
    "flat_grad",
    "trpo_step",
]
