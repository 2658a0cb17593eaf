"""Learned components: the R3L local policy."""

from __future__ import annotations

from r3l_torchrl.modules.local_policy import (
    BLRLocalPolicy,
    LocalPolicy,
    RandomLocalPolicy,
    RandomFourierFeatures,
    blr_posterior,
)

__all__ = [
    "BLRLocalPolicy",
    "LocalPolicy",
    "RandomFourierFeatures",
    "RandomLocalPolicy",
    "blr_posterior",
]
