"""Collectors: R3L exploration as a TorchRL collector."""

from __future__ import annotations

from r3l_torchrl.collectors.r3l import R3LCollector, RunSummary

__all__ = ["R3LCollector", "RunSummary"]
