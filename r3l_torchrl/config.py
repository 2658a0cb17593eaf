"""Config dataclasses to command lines: each field's doc becomes its ``--help``."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any, get_type_hints

__all__ = ["add_dataclass_arguments", "config_from_args"]


def _parse_optional_float(text: str) -> float | None:
    return None if text.lower() in ("none", "null") else float(text)


def add_dataclass_arguments(parser: argparse.ArgumentParser, cls: type) -> None:
    """Adds one ``--field-name`` option per dataclass field (help from ``metadata["help"]``)."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flag = "--" + f.name.replace("_", "-")
        kind = hints[f.name]
        help_text = f.metadata.get("help", "")
        default = f.default
        kwargs: dict[str, Any] = {"default": default, "help": f"{help_text} (default: {default})"}
        if "choices" in f.metadata:
            kwargs["choices"] = f.metadata["choices"]
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, **kwargs)
            continue
        if kind == (float | None):
            kwargs["type"] = _parse_optional_float
        elif kind == (str | None):
            kwargs["type"] = str
        elif kind in (int, float, str):
            kwargs["type"] = kind
        parser.add_argument(flag, **kwargs)


def config_from_args(cls: type, args: argparse.Namespace) -> Any:
    return cls(**{f.name: getattr(args, f.name) for f in dataclasses.fields(cls)})
