"""Shared builders for the simulator tests: simple_room episodes in the real R2R_VLNCE schema and
a small box house with its sidecar."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from vln.plugins.envs.vlnce.episodes import VLNEpisode, write_r2r
from vln.plugins.envs.vlnce.renderer import Boxes
from vln.plugins.envs.vlnce.simulator import (
    SceneSpec,
    Simulator,
    expert_trajectory,
    load_scene,
    quaternion_from_heading,
)

ROOT = Path(__file__).resolve().parents[1]
SIMPLE_ROOM = ROOT.parent / "shared" / "data" / "scenes" / "simple_room.glb"


def simple_room_path() -> Path:
    if not SIMPLE_ROOM.is_file():
        pytest.skip(f"{SIMPLE_ROOM} not present (shared data is laid beside the checkout)")
    return SIMPLE_ROOM


def make_episodes(scene_path: Path, scene_id: str, up_axis: str, n: int, seed: int,
                  min_distance: float = 2.0) -> list[VLNEpisode]:
    """Episodes whose reference path and gt actions come from the expert, as VLN-CE's do."""
    scene = load_scene(SceneSpec(str(scene_path), up_axis))
    rng = np.random.default_rng(seed)
    out: list[VLNEpisode] = []
    while len(out) < n:
        start, goal = scene.navgrid.sample_navigable(rng, 2)
        geo = scene.navgrid.geodesic_distance(start, goal)
        if not np.isfinite(geo) or geo < min_distance:
            continue
        heading = float(rng.uniform(-np.pi, np.pi))
        sim = Simulator(scene)
        sim.reset(start, heading)
        actions, locations = expert_trajectory(sim, goal)
        i = len(out)
        out.append(VLNEpisode(
            episode_id=str(100 + i), instruction_id=str(100 + i),
            instruction=f"Walk to spot {i}, then stop.", scene_id=scene_id,
            start_position=scene.navgrid.snap(start).tolist(),
            start_rotation=quaternion_from_heading(heading),
            goal_position=goal.tolist(), goal_radius=3.0,
            reference_path=scene.navgrid.shortest_path(start, goal).tolist(),
            gt_locations=locations, gt_actions=actions, geodesic_distance=geo, trajectory_id=str(i)))
    return out


def simple_room_dataset(tmp: Path, splits: dict[str, int] | None = None) -> tuple[Path, Path]:
    """(episodes_dir, scenes_dir) with simple_room under ``scenes/simple_room/`` and R2R files."""
    src = simple_room_path()
    scenes = tmp / "scenes"
    (scenes / "simple_room").mkdir(parents=True, exist_ok=True)
    dst = scenes / "simple_room" / "simple_room.glb"
    shutil.copy(src, dst)
    episodes = tmp / "R2R_VLNCE_v1-3_preprocessed"
    for k, (split, n) in enumerate((splits or {"train": 4, "val_seen": 3}).items()):
        write_r2r(episodes, split, make_episodes(dst, "simple_room/simple_room.glb", "z", n, seed=k))
    return episodes, scenes


def box_house() -> Boxes:
    """Two rooms joined by a doorway, walls floor to ceiling, a lintel and a few furniture boxes."""
    rows = [
        ([-5, -0.1, -4], [5, 0.0, 4], [200, 180, 150]),  # floor
        ([-5, 2.5, -4], [5, 2.6, 4], [240, 240, 240]),  # ceiling
        ([-5, 0, -4], [-4.9, 2.5, 4], [150, 150, 200]),
        ([4.9, 0, -4], [5, 2.5, 4], [150, 200, 150]),
        ([-5, 0, -4], [5, 2.5, -3.9], [200, 150, 150]),
        ([-5, 0, 3.9], [5, 2.5, 4], [100, 100, 100]),
        ([-0.05, 0, -4], [0.05, 2.5, -0.5], [120, 60, 60]),  # dividing wall with a 1 m doorway
        ([-0.05, 0, 0.5], [0.05, 2.5, 4], [120, 60, 60]),
        ([-0.05, 2.0, -0.5], [0.05, 2.5, 0.5], [120, 60, 60]),  # lintel
        ([-3.5, 0, -3.0], [-2.5, 0.8, -2.0], [200, 40, 40]),  # table
        ([2.0, 0, 1.5], [3.5, 0.5, 2.5], [40, 40, 200]),  # sofa
        ([3.0, 0, -3.5], [3.4, 1.8, -3.1], [40, 160, 40]),  # tall plant
        ([-4.0, 0, 2.0], [-3.0, 0.05, 3.0], [160, 120, 60]),  # rug, below max climb
    ]
    lo = np.array([r[0] for r in rows], dtype=np.float64)
    hi = np.array([r[1] for r in rows], dtype=np.float64)
    return Boxes(lo, hi, np.array([r[2] for r in rows], dtype=np.uint8))
