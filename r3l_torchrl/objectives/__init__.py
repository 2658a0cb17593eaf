"""Losses: TRPO (TorchRL has none), its pure maths, the linear baseline, the
demonstration terms (Q-filtered behaviour cloning for DDPG, DAPG's weight for TRPO) and
DDPG's soft target update in one fused call."""

from __future__ import annotations

from r3l_torchrl.objectives.baselines import LinearFeatureBaseline, ValueNetworkBaseline, returns_to_go
from r3l_torchrl.objectives.demo_bc import dapg_demo_advantage, demo_bc_loss, q_filtered_bc
from r3l_torchrl.objectives.functional import (
    backtracking_line_search,
    conjugate_gradient,
    fisher_vector_product,
    flat_grad,
)
from r3l_torchrl.objectives.target_update import FusedSoftUpdate
from r3l_torchrl.objectives.trpo import TRPOLoss, TRPOStep, trpo_step

__all__ = [
    "FusedSoftUpdate",
    "LinearFeatureBaseline",
    "TRPOLoss",
    "TRPOStep",
    "ValueNetworkBaseline",
    "backtracking_line_search",
    "conjugate_gradient",
    "dapg_demo_advantage",
    "demo_bc_loss",
    "fisher_vector_product",
    "flat_grad",
    "q_filtered_bc",
    "returns_to_go",
    "trpo_step",
]
