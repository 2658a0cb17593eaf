"""Learned components: the R3L local policies, their regression, and the RL actor and critic."""

from __future__ import annotations

from r3l_torchrl.modules.actor import deterministic_actor, make_actor, make_critic, policy_mean_parameters
from r3l_torchrl.modules.blr import BLRModel
from r3l_torchrl.modules.local_policy import (
    BLRLocalPolicy,
    DeltaFeatures,
    LocalPolicy,
    RandomFourierFeatures,
    RandomLocalPolicy,
    ResidualBLRLocalPolicy,
    blr_posterior,
)

__all__ = [
    "BLRLocalPolicy",
    "BLRModel",
    "DeltaFeatures",
    "LocalPolicy",
    "RandomFourierFeatures",
    "RandomLocalPolicy",
    "ResidualBLRLocalPolicy",
    "blr_posterior",
    "deterministic_actor",
    "make_actor",
    "make_critic",
    "policy_mean_parameters",
]
