"""Losses: TRPO (TorchRL has none), its pure maths, the linear baseline, and the
Q-filtered behaviour-cloning term for DDPG."""

from __future__ import annotations

from r3l_torchrl.objectives.baselines import LinearFeatureBaseline, ValueNetworkBaseline
from r3l_torchrl.objectives.demo_bc import demo_bc_loss, q_filtered_bc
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
    "demo_bc_loss",
    "fisher_vector_product",
    "flat_grad",
    "q_filtered_bc",
    "trpo_step",
]
