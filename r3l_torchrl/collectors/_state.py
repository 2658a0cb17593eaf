"""A collector's state as tensors only, so that TorchRL can ship it and ``torch.load`` reads
it with its default ``weights_only=True``.

:func:`pack_state` turns nested dicts, lists and tuples of NumPy arrays, tensors and plain
values (numbers of any size, strings, bools, ``None``) into ``{"structure": uint8 tensor
of JSON, "arrays": {"0": tensor, ...}}``; :func:`unpack_state` inverts it exactly (NumPy
arrays come back with their dtype, tensors as tensors). Nothing is pickled.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = ["pack_state", "unpack_state"]


def pack_state(obj: Any) -> OrderedDict[str, Any]:
    arrays: dict[str, torch.Tensor] = {}

    def enc(x: Any) -> Any:
        if isinstance(x, np.ndarray):
            arrays[key := str(len(arrays))] = torch.from_numpy(np.ascontiguousarray(x).copy())
            return {"__array__": key}
        if isinstance(x, torch.Tensor):
            arrays[key := str(len(arrays))] = x.detach().cpu().clone()
            return {"__tensor__": key}
        if isinstance(x, Mapping):
            return {"__dict__": [[str(k), enc(v)] for k, v in x.items()]}
        if isinstance(x, tuple):
            return {"__tuple__": [enc(v) for v in x]}
        if isinstance(x, list):
            return [enc(v) for v in x]
        if isinstance(x, np.generic):
            return x.item()
        if x is None or isinstance(x, bool | int | float | str):
            return x
        raise TypeError(f"cannot pack a {type(x).__name__} into a collector state")

    structure = json.dumps(enc(obj)).encode()
    return OrderedDict(structure=torch.frombuffer(bytearray(structure), dtype=torch.uint8).clone(), arrays=arrays)


def unpack_state(state: Mapping[str, Any]) -> Any:
    arrays = state["arrays"]

    def dec(x: Any) -> Any:
        if isinstance(x, list):
            return [dec(v) for v in x]
        if not isinstance(x, dict):
            return x
        if "__array__" in x:
            return arrays[x["__array__"]].numpy().copy()
        if "__tensor__" in x:
            return arrays[x["__tensor__"]].clone()
        if "__tuple__" in x:
            return tuple(dec(v) for v in x["__tuple__"])
        return {k: dec(v) for k, v in x["__dict__"]}

    return dec(json.loads(bytes(state["structure"].numpy().tobytes()).decode()))
