"""Tracking: wandb (online, offline or off) and CSV beside it, one ``log(metrics, step)``."""

from __future__ import annotations

import dataclasses
import functools
import os
from pathlib import Path
from typing import Any

from r3l_torchrl._io import atomic_file
from r3l_torchrl.train.config import TrainConfig

__all__ = ["Tracker", "truncate_csv", "wandb_mode"]


class Tracker:
    """wandb (online, offline or off) and CSV, with one ``log(metrics, step)``.

    ``resume_at``: a resumed run's checkpoint timestep. The CSV rows logged after it
    (by the interrupted process, past its last checkpoint) are dropped, since the
    resumed run logs them again, and the wandb run of the folder (its id in
    ``DIR/wandb_run_id``) is continued rather than a new one started.
    """

    def __init__(self, cfg: TrainConfig, out: Path, *, resume_at: int | None = None) -> None:
        from torchrl.record.loggers import CSVLogger

        exp = out.name
        if resume_at is not None:
            truncate_csv(out / "csv", resume_at)
        self.csv = CSVLogger(exp, log_dir=str(out / "csv"))
        self.wandb = None
        self.wandb_mode = wandb_mode(cfg.wandb)
        if self.wandb_mode != "disabled":
            from torchrl.record.loggers import WandbLogger

            id_file = out / "wandb_run_id"
            run_id = id_file.read_text().strip() if resume_at is not None and id_file.exists() else None
            self.wandb = WandbLogger(
                exp,
                offline=self.wandb_mode == "offline",
                save_dir=str(out),
                project="r3l_torchrl",
                config=dataclasses.asdict(cfg),
                id=run_id,
                resume="allow",
                settings=_quiet_wandb(),
            )
            id_file.write_text(self.wandb.experiment.id + "\n")
        if resume_at is None:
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


def truncate_csv(folder: Path, step: int) -> None:
    """Drops the rows of every ``scalars/*.csv`` under ``folder`` logged after ``step``."""
    for path in folder.glob("*/scalars/**/*.csv"):
        lines = path.read_text().splitlines(keepends=True)
        kept = [line for line in lines if line.strip() and float(line.split(",", 1)[0]) <= step]
        if len(kept) != len(lines):
            atomic_file(path, functools.partial(_write_text, text="".join(kept)))


def _quiet_wandb() -> Any:
    """wandb's settings for a run that prints nothing of its own (the run's last line is
    ``r3l train``'s result, not wandb's summary block)."""
    import wandb

    return wandb.Settings(silent=True)


def _write_text(path: str, *, text: str) -> None:
    Path(path).write_text(text)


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
