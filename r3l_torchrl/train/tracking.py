"""Tracking: wandb (online, offline or off) and CSV beside it, one ``log(metrics, step)``."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from r3l_torchrl.train.config import TrainConfig

__all__ = ["Tracker", "wandb_mode"]


class Tracker:
    """wandb (online, offline or off) and CSV, with one ``log(metrics, step)``."""

    def __init__(self, cfg: TrainConfig, out: Path) -> None:
        from torchrl.record.loggers import CSVLogger

        exp = out.name
        self.csv = CSVLogger(exp, log_dir=str(out / "csv"))
        self.wandb = None
        self.wandb_mode = wandb_mode(cfg.wandb)
        if self.wandb_mode != "disabled":
            from torchrl.record.loggers import WandbLogger

            self.wandb = WandbLogger(exp, offline=self.wandb_mode == "offline", save_dir=str(out),
                                     project="r3l_torchrl", config=dataclasses.asdict(cfg))
        self.csv.log_hparams(dataclasses.asdict(cfg))

    def log(self, metrics: dict[str, float], step: int) -> None:
        for name, value in metrics.items():
            self.csv.log_scalar(name, float(value), step=step)
            if self.wandb is not None:
                self.wandb.log_scalar(name, float(value), step=step)

    def close(self) -> None:
        if self.wandb is not None:
            import wandb

            wandb.finish()


def wandb_mode(mode: str) -> str:
    """``auto``: ``WANDB_MODE`` if set, else online with an account, offline without.

    An account is what ``wandb login`` leaves: ``WANDB_API_KEY`` or a netrc entry for
    the wandb host (checked without importing wandb, and without any network).
    """
    if mode != "auto":
        return mode
    if os.environ.get("WANDB_MODE") in ("offline", "disabled", "online"):
        return os.environ["WANDB_MODE"]
    if os.environ.get("WANDB_API_KEY"):
        return "online"
    import netrc
    from urllib.parse import urlparse

    host = urlparse(os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai")).hostname or "api.wandb.ai"
    try:
        return "online" if netrc.netrc().authenticators(host) else "offline"
    except (OSError, netrc.NetrcParseError):
        return "offline"
