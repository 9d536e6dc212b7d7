"""Env plugin ``blocks``: Misra et al. (2017) blocks world on the Bisk et al. (2016) corpus.

Registration only; numpy, gymnasium and the data loader are imported by the factory, so listing
plugins stays fast. ``import vln.plugins.envs.blocks.env`` registers ``vln/Blocks-v0`` with
gymnasium.

Per-episode metric: ``info["metrics"] == {"distance_error": x}`` at the end of every episode
(block lengths, summed over blocks). The results table aggregates it into the two columns of the
paper: ``distance_error`` (the mean) and ``distance_error_median`` (``table_metrics``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vln import hookimpl

SHAPING = ("full", "none", "f1", "f2")


@dataclass
class BlocksConfig:
    # "" = $VLN_BLOCKS_DATA, else <data_dir>/blocks-bisk2016, else ../shared/data/blocks-bisk2016
    data_dir: str = ""
    decoration: str = "both"  # digit | logo | both
    reward_shaping: str = "full"  # full (F1 + F2) | none | f1 | f2
    delta: float = 0.02  # verbosity penalty of every non-STOP action
    delta_f: float = 0.02  # phi2 when the action does not follow the demonstration
    horizon: int = 40  # J: actions per episode, STOP included
    image_size: int = 120
    history: int = 4  # K previous images stacked with the current one
    step_size: float = 0.1
    table_half: float = 1.25  # the Unity ground plane (10 m plane scaled by 0.25) is 2.5 m wide
    collision_tolerance: float = 0.002
    train_split: str = "train"
    eval_splits: list[str] = field(default_factory=lambda: ["dev", "test"])
    max_episodes: int | None = None  # per split, a fixed random subset, for quick runs


def make_benchmark(cfg: Any, *, seed: int = 0, data_dir: Path | None = None, **_: Any) -> Any:
    from vln.plugins.envs.blocks.env import BlocksBenchmark

    return BlocksBenchmark(cfg, data_dir=data_dir, seed=seed)


@hookimpl
def register_envs(register):
    register("blocks", make_benchmark, BlocksConfig)
