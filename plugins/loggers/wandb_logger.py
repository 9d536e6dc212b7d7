"""Weights & Biases: a sweep is one wandb group and each job a run named by its overrides,
so the ablation table can be rebuilt in the wandb UI from the runs' config."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any


class WandbLogger:
    def __init__(self, cfg: Any, *, run_dir: Path, config: dict, choices: dict, hydra: dict) -> None:
        import wandb

        self._wandb = wandb
        mode = cfg.mode or os.environ.get("WANDB_MODE") or "online"
        self.run = wandb.init(
            project=cfg.project,
            entity=cfg.entity,
            group=hydra.get("sweep_dir") or None,
            name=hydra.get("override_dirname") or Path(run_dir).name,
            dir=str(run_dir),
            config={**config, "choices": choices},
            tags=list(cfg.tags),
            mode=mode,
            reinit="finish_previous",
        )

    def log_config(self, config: dict[str, Any]) -> None:
        self.run.config.update(config, allow_val_change=True)

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None:
        self.run.log(dict(metrics), step=step)

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        path = Path(path)
        artifact = self._wandb.Artifact(name or path.name.replace(".", "-"), type="result")
        if path.is_dir():
            artifact.add_dir(str(path))
        else:
            artifact.add_file(str(path))
        self.run.log_artifact(artifact)

    def finish(self) -> None:
        self.run.finish()
