"""Built-in loggers: ``local`` (JSONL + CSV in the run dir, the default) and ``wandb``."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vln import hookimpl


@dataclass
class LocalConfig:
    filename: str = "metrics.jsonl"


@dataclass
class WandbConfig:
    project: str = "vln"
    entity: str | None = None
    # None: honour WANDB_MODE (online, offline, disabled); set to force one.
    mode: str | None = None
    tags: list[str] = field(default_factory=list)
    log_episodes: bool = True


def _local(cfg: Any, *, run_dir: Path, **_: Any) -> Any:
    from vln.plugins.loggers.local import LocalLogger

    return LocalLogger(Path(run_dir) / cfg.filename)


def _wandb(cfg: Any, *, run_dir: Path, config: dict, choices: dict, hydra: dict, **_: Any) -> Any:
    from vln.plugins.loggers.wandb_logger import WandbLogger

    return WandbLogger(cfg, run_dir=Path(run_dir), config=config, choices=choices, hydra=hydra)


@hookimpl
def register_loggers(register):
    register("local", _local, LocalConfig)
    register("wandb", _wandb, WandbConfig)
