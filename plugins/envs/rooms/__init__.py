"""Procedurally generated houses with R2R-style episodes: the default, download-free VLN benchmark.

``env=rooms`` generates (once, cached by the hash of its generation settings) multi-room houses
with named, coloured furniture, saved as y-up ``.glb`` scenes plus box sidecars, and episodes in
the R2R_VLNCE_v1-3 schema, then serves them through the ``vlnce`` simulator's ``VLNCEBenchmark``:
one loader and one simulator for generated and real data.

Public API:
  ``RoomsConfig``  the Hydra config of ``env=rooms`` (generation sizes + sensor/sim options).
  ``generate(cfg, out_dir, progress=True, grid_cache="") -> Path``  generate the dataset of ``cfg`` (a
      ``RoomsConfig`` or its DictConfig) under the folder ``out_dir`` as ``out_dir/rooms-<hash>``
      and return that path; a dataset already there is reused. The env factory calls it, so
      ``vln data generate env=rooms [env.<field>=...]`` and the first run both generate.
  ``make_benchmark(cfg, *, seed, data_dir, cache_dir)``  the env factory: a ``RoomsBenchmark`` (the
      simulator's ``VLNCEBenchmark`` plus ``root``, the dataset folder, and ``summary``).

Modules: ``house`` (floor plans, furniture, ``.glb`` + sidecar), ``language`` (instructions),
``sampling`` (starts, goals, paths, expert), ``dataset`` (splits, dataset folder), ``benchmark``
(``RoomsBenchmark``), ``labels`` (room-type labels on the training split's frames). This module
imports none of them at import time, nor numpy or torch:
``vln --help`` stays fast.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vln import hookimpl

__all__ = ["RoomsConfig", "generate", "make_benchmark", "register_envs"]


@dataclass
class RoomsConfig:
    """``env=rooms``. Sizes are episodes per split (``instructions_per_path`` episodes share a path).

    Changing any generation field makes (and caches) a new dataset; the sensor fields
    (``resolution``, ``hfov``, ``sensor_height``, ...) only change what the simulator renders.
    """

    seed: int = 0  # of the dataset, not of the run: every run seed sees the same houses
    train_houses: int = 30
    val_unseen_houses: int = 8
    test_houses: int = 8
    train_episodes: int = 1200
    val_seen_episodes: int = 150
    val_unseen_episodes: int = 150
    test_episodes: int = 150
    instructions_per_path: int = 3
    min_rooms: int = 5
    max_rooms: int = 6
    min_path_length: float = 5.0
    max_path_length: float = 14.0
    goals_per_start: int = 3
    goal_separation: float = 6.0  # metres between the goals of one start (> 2 x the 3 m success radius)
    cross_room_prob: float = 0.85
    # simulator: these also shape the episodes (grid, expert), so they are part of the hash
    agent_radius: float = 0.1
    agent_height: float = 1.5
    max_climb: float = 0.2
    cell_size: float = 0.05
    forward_step: float = 0.25
    turn_angle: float = 15.0
    allow_sliding: bool = True
    expert_goal_radius: float = 0.5
    max_steps: int = 500
    # sensors: rendering only
    resolution: int = 64
    hfov: float = 90.0
    sensor_height: float = 1.25
    min_depth: float = 0.0
    max_depth: float = 10.0
    # loaded houses kept per process (~40 MB each): above the training houses, a shuffled round
    # finds every house loaded rather than building its grid again (~0.4 s a reset)
    scene_cache: int = 32
    # keep each house's built navigation grid in the run's cache_dir (grids/), so that a process
    # loading it again reads it (0.1 s) instead of building it from the mesh (1.5 s)
    grid_cache: bool = True
    reward: str = "distance"  # what RL trainers and trainer.rl_weight learn from (SimSettings)
    success_reward: float = 2.5  # added to either reward on a successful STOP
    # grid of room-type labels on the training split's frames (``labels.RoomLabels``), what the
    # CMA policy's room head learns from; 0: none
    room_labels: int = 4
    train_split: str = "train"
    eval_splits: list[str] = field(default_factory=lambda: ["val_seen", "val_unseen"])
    data_dir: str | None = None  # default: the run's data_dir
    workers: int = 2  # generation processes


def generate(cfg: Any, out_dir: str | Path, progress: bool = True, grid_cache: str = "") -> Path:
    from .dataset import ensure, spec_from_config

    return ensure(
        spec_from_config(cfg),
        Path(out_dir).expanduser(),
        workers=int(getattr(cfg, "workers", 2) or 1),
        progress=progress,
        grid_cache=grid_cache,
    )


def make_benchmark(cfg: Any, *, seed: int = 0, data_dir: Path | None = None, cache_dir: Path | None = None,
                   **_: Any) -> Any:
    """Factory of ``env=rooms``: generate the dataset if needed, then a ``RoomsBenchmark`` over it."""
    from vln.plugins.envs.vlnce.config import SimSettings, grid_folder

    from .benchmark import RoomsBenchmark

    del seed  # the dataset has its own seed (cfg.seed); the run seed drives the episode order
    grids = grid_folder(bool(cfg.grid_cache), cache_dir)
    root = generate(cfg, Path(cfg.data_dir or data_dir or "data").expanduser(), grid_cache=grids)
    size = (int(cfg.resolution), int(cfg.resolution))
    settings = SimSettings.from_preset(
        "r2r",
        rgb_size=size,
        depth_size=size,
        hfov=float(cfg.hfov),
        sensor_height=float(cfg.sensor_height),
        min_depth=float(cfg.min_depth),
        max_depth=float(cfg.max_depth),
        agent_radius=float(cfg.agent_radius),
        agent_height=float(cfg.agent_height),
        max_climb=float(cfg.max_climb),
        cell_size=float(cfg.cell_size),
        forward_step=float(cfg.forward_step),
        turn_angle=float(cfg.turn_angle),
        allow_sliding=bool(cfg.allow_sliding),
        max_steps=int(cfg.max_steps),
        up_axis="y",
        expert_goal_radius=float(cfg.expert_goal_radius),
        use_box_renderer=True,
        scene_cache=int(cfg.scene_cache),
        grid_cache=grids,
        reward=str(cfg.reward),
        success_reward=float(cfg.success_reward),
    )
    return RoomsBenchmark(
        root, settings=settings, train_split=cfg.train_split, eval_splits=tuple(cfg.eval_splits),
        room_label_grid=int(cfg.room_labels),
    )


@hookimpl
def register_envs(register: Any) -> None:
    register("rooms", make_benchmark, RoomsConfig)
