"""The TensorDict layout of tree transitions (the collector's batches and demonstrations)."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from r3l_torchrl.planning.tree import SearchTree

__all__ = ["tree_transitions"]


def tree_transitions(tree: SearchTree, src: np.ndarray, dst: np.ndarray, run: int) -> TensorDict:
    """The transitions ``src[i] -> dst[i]`` of ``tree`` as a TensorDict ``[len(dst)]``.

    TorchRL's keys (``observation``, ``action``, ``("next", ...)``, ``("collector",
    "traj_ids")`` = ``run``), each side's ``snapshot``, ``("next", "is_goal")``, and
    ``("tree", "node" | "parent" | "depth")``; the layout of the collector's batches and
    demonstrations alike.
    """
    n = len(dst)
    term = torch.from_numpy(tree.terminated[dst].copy()).unsqueeze(-1)
    trunc = torch.from_numpy(tree.truncated[dst].copy()).unsqueeze(-1)
    t = torch.from_numpy
    return TensorDict(
        {
            "observation": t(tree.observation[src].copy()),
            "snapshot": t(tree.snapshot[src].copy()),
            "action": t(tree.action[dst].copy()),
            "next": {
                "observation": t(tree.observation[dst].copy()),
                "snapshot": t(tree.snapshot[dst].copy()),
                "reward": t(tree.reward[dst].astype(np.float32)).unsqueeze(-1),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
                "is_goal": t(tree.is_goal[dst].copy()).unsqueeze(-1),
            },
            "collector": {"traj_ids": torch.full((n,), run, dtype=torch.int64)},
            "tree": {
                "node": t(dst.astype(np.int64)),
                "parent": t(src.astype(np.int64)),
                "depth": t(tree.depth[dst].copy()),
            },
        },
        batch_size=[n],
    )
