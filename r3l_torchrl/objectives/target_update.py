"""Soft (Polyak) target updates: TorchRL's ``SoftUpdate``, every leaf in one call."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SoftUpdate

__all__ = ["FusedSoftUpdate"]


class FusedSoftUpdate(SoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate` with one ``torch._foreach_lerp_`` a step.

    ``target <- target + tau (source - target)`` for every target parameter, as TorchRL
    computes it: its ``step`` calls ``TensorDict.lerp_`` on each parameter group, which is
    ``torch._foreach_lerp_`` over the group's leaves, after building a ``.data``
    TensorDict of the group's target and of its source. This passes the leaves' ``.data``
    to one ``torch._foreach_lerp_``, so the targets are bitwise TorchRL's
    (``tests/test_train.py``) and a DDPG step is cheaper (``benchmarks/ddpg_update.py``).
    Construction, ``init_`` and the state dict are TorchRL's.
    """

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before step()")
        for name in self._target_names:  # (as TorchRL's step: the loss module's target attributes)
            getattr(self.loss_module, name)
        targets: list[torch.Tensor] = []
        sources: list[torch.Tensor] = []
        for key, source in self._sources.items():
            target = self._targets.get(f"target_{key}")
            if target.requires_grad:
                raise RuntimeError("the target parameter is part of a graph.")
            targets += _leaves(target)
            sources += _leaves(source)
        torch._foreach_lerp_(targets, sources, 1 - self.eps)


def _leaves(value: torch.Tensor | TensorDictBase) -> list[torch.Tensor]:
    """The ``.data`` of a tensor, or of a TensorDict's leaves in ``TensorDict.lerp_``'s order."""
    if isinstance(value, torch.Tensor):
        return [value.data]
    return [leaf.data for leaf in value.values(True, True)]
