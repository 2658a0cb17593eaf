"""Learned components: the R3L local policy."""

from __future__ import annotations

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
    "DeltaFeatures",
    "LocalPolicy",
    "RandomFourierFeatures",
    "RandomLocalPolicy",
    "ResidualBLRLocalPolicy",
    "blr_posterior",
]
