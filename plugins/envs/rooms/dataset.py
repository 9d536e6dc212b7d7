"""The ``rooms`` dataset: houses, episodes and instructions for every split, written in one go.

Layout of a generated dataset (``<data_dir>/rooms-<hash>/``)::

    scenes/<house>.glb            y-up glTF, vertex colours
    scenes/<house>.boxes.json     box sidecar for the simulator's box renderer (+ rooms, objects)
    episodes/<split>/<split>.json.gz, <split>_gt.json.gz     R2R_VLNCE_v1-3 schema
    dataset.json                  the generation config, its hash and per-split statistics

Splits: ``train`` and ``val_seen`` share the train houses (val_seen never repeats a train
start/goal pair); ``val_unseen`` and ``test`` each have houses of their own. The hash covers
everything that changes the files (and a format version), so changing a size makes a new folder
and an old one is reused as is. Generation writes into a temporary folder renamed into place at
the end: a killed run never leaves half a dataset under the final name.
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import shutil
import sys
import time
from collections.abc import Iterable
from contextlib import nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vln.errors import UserError

FORMAT_VERSION = 10
SPLITS = ("train", "val_seen", "val_unseen", "test")
_SPLIT_CODE = {"train": 1, "val_seen": 2, "val_unseen": 3, "test": 4}


@dataclass(frozen=True)
class GenerationSpec:
    """Everything that determines the generated files; its hash names the dataset folder."""

    seed: int = 0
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
    goal_separation: float = 6.0
    cross_room_prob: float = 0.85
    path_clearance: float = 0.2  # extra radius of the agent the reference paths are planned for
    # simulator settings the episodes depend on (grid, expert)
    agent_radius: float = 0.1
    agent_height: float = 1.5
    max_climb: float = 0.2
    cell_size: float = 0.05
    forward_step: float = 0.25
    turn_angle: float = 15.0
    allow_sliding: bool = True
    expert_goal_radius: float = 0.5
    max_steps: int = 500
    version: int = field(default=FORMAT_VERSION)

    def digest(self) -> str:
        text = json.dumps(asdict(self), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    def check(self) -> None:
        for name in ("train_houses", "val_unseen_houses", "test_houses"):
            if getattr(self, name) < 1:
                raise UserError(f"env.{name} must be at least 1, got {getattr(self, name)}")
        for name in ("train_episodes", "val_seen_episodes", "val_unseen_episodes", "test_episodes"):
            if getattr(self, name) < 0:
                raise UserError(f"env.{name} must be >= 0, got {getattr(self, name)}")
        if self.instructions_per_path < 1:
            raise UserError(f"env.instructions_per_path must be >= 1, got {self.instructions_per_path}")
        if not 0 < self.min_path_length < self.max_path_length:
            raise UserError(
                f"env path length range [{self.min_path_length}, {self.max_path_length}] "
                f"must satisfy 0 < min < max"
            )
        if not 2 <= self.min_rooms <= self.max_rooms <= 8:
            raise UserError(
                f"env house size range [{self.min_rooms}, {self.max_rooms}] must satisfy "
                f"2 <= min_rooms <= max_rooms <= 8"
            )


@dataclass(frozen=True)
class _HouseJob:
    group: str  # train | val_unseen | test: which houses
    index: int
    seed: int
    spec: GenerationSpec
    scenes_dir: str
    paths: tuple[tuple[str, int], ...]  # (split, number of paths) in generation order
    grid_cache: str = ""  # where the house's navigation grid is saved for the runs (``SceneSpec``)


def spec_from_config(cfg: Any) -> GenerationSpec:
    """The generation fields of a ``RoomsConfig`` (dataclass or DictConfig); the rest is ignored."""
    names = [f for f in GenerationSpec.__dataclass_fields__ if f != "version"]
    values = {n: getattr(cfg, n) for n in names if getattr(cfg, n, None) is not None}
    spec = GenerationSpec(**values)
    spec.check()
    return spec


def dataset_dir(data_dir: Path, spec: GenerationSpec) -> Path:
    return Path(data_dir) / f"rooms-{spec.digest()}"


def ensure(spec: GenerationSpec, data_dir: Path, *, workers: int = 2, progress: bool = True,
           grid_cache: str = "") -> Path:
    """The dataset folder for ``spec`` under ``data_dir``, generated first if it is not there."""
    out = dataset_dir(data_dir, spec)
    if (out / "dataset.json").is_file():
        return out
    return generate_into(spec, out, workers=workers, progress=progress, grid_cache=grid_cache)


def _house_seed(spec: GenerationSpec, group: str, index: int) -> int:
    return int(np.random.SeedSequence([spec.seed, _SPLIT_CODE[group], index]).generate_state(1)[0])


def _share(total: int, parts: int) -> list[int]:
    return [total // parts + (1 if k < total % parts else 0) for k in range(parts)]


def _jobs(spec: GenerationSpec, scenes_dir: Path, grid_cache: str = "") -> list[_HouseJob]:
    per = spec.instructions_per_path

    def paths(n_episodes: int) -> int:
        # a fifth more than needed: houses too small for some starts' goals leave a shortfall,
        # which the others' surplus covers when the splits are assembled
        return math.ceil(math.ceil(n_episodes / per) * 1.2)

    jobs = []
    train = _share(paths(spec.train_episodes), spec.train_houses)
    seen = _share(paths(spec.val_seen_episodes), spec.train_houses)
    for i in range(spec.train_houses):
        jobs.append(
            _HouseJob(
                "train",
                i,
                _house_seed(spec, "train", i),
                spec,
                str(scenes_dir),
                (("train", train[i]), ("val_seen", seen[i])),
                grid_cache,
            )
        )
    for group, n_houses, n_eps in (
        ("val_unseen", spec.val_unseen_houses, spec.val_unseen_episodes),
        ("test", spec.test_houses, spec.test_episodes),
    ):
        share = _share(paths(n_eps), n_houses)
        for i in range(n_houses):
            jobs.append(
                _HouseJob(group, i, _house_seed(spec, group, i), spec, str(scenes_dir), ((group, share[i]),),
                          grid_cache)
            )
    return jobs


def _run_job(job: _HouseJob) -> list[dict[str, Any]]:
    """One house: build and save it, then sample its paths and phrase their instructions."""
    from vln.plugins.envs.rooms.house import HouseSpec, generate_house
    from vln.plugins.envs.rooms.language import instructions
    from vln.plugins.envs.rooms.sampling import PathSpec, sample_paths
    from vln.plugins.envs.vlnce.navgrid import NavGrid
    from vln.plugins.envs.vlnce.simulator import SceneSpec, Simulator, clear_scene_cache, load_scene

    spec = job.spec
    house = generate_house(job.seed, HouseSpec(min_rooms=spec.min_rooms, max_rooms=spec.max_rooms))
    name = f"{job.group}_{job.index:03d}"
    glb = Path(job.scenes_dir) / f"{name}.glb"
    house.save(glb)
    scene = load_scene(
        SceneSpec(str(glb), "y", spec.cell_size, spec.agent_radius, spec.agent_height, spec.max_climb, True,
                  job.grid_cache)
    )
    sim = Simulator(
        scene, forward_step=spec.forward_step, turn_angle=spec.turn_angle, allow_sliding=spec.allow_sliding
    )
    planner = NavGrid.from_mesh(
        scene.mesh,
        cell_size=max(spec.cell_size, 0.1),
        agent_radius=spec.agent_radius + spec.path_clearance,
        agent_height=spec.agent_height,
        max_climb=spec.max_climb,
    )
    path_spec = PathSpec(
        spec.min_path_length,
        spec.max_path_length,
        spec.cross_room_prob,
        spec.goals_per_start,
        spec.goal_separation,
        spec.expert_goal_radius,
        spec.max_steps,
    )
    used: set[tuple[tuple[int, int], int]] = set()
    records = []
    for split, n in job.paths:
        rng = np.random.default_rng([job.seed, _SPLIT_CODE[split]])
        group, last_start = -1, None
        for k, p in enumerate(sample_paths(house, sim, planner, rng, n, path_spec, exclude=used)):
            texts = instructions(
                house,
                p.locations,
                p.heading,
                p.goal,
                spec.instructions_per_path,
                np.random.default_rng([job.seed, _SPLIT_CODE[split], k, 7]),
            )
            if last_start is None or not np.array_equal(p.start, last_start):
                group, last_start = group + 1, p.start
            records.append(
                {
                    "split": split,
                    "scene_id": f"{name}.glb",
                    "start_group": group,
                    "start_position": _r(p.start),
                    "start_rotation": [round(v, 6) for v in p.rotation],
                    "goal_position": _r(p.goal_position),
                    "reference_path": [_r(q) for q in p.path],
                    "gt_locations": [_r(q) for q in p.locations],
                    "gt_actions": list(p.actions),
                    "geodesic_distance": round(float(p.geodesic), 4),
                    "instructions": texts,
                    "goal_object": p.goal.phrase,
                    "goal_room": house.rooms[p.goal.room].type,
                    "start_room": house.rooms[p.start_room].type,
                    "crosses_door": p.start_room != p.goal.room,
                }
            )
    clear_scene_cache()  # one house per job: keep worker memory flat
    return records


def _r(v: Iterable[float]) -> list[float]:
    return [round(float(x), 4) for x in v]


def generate_into(spec: GenerationSpec, out: Path, *, workers: int = 2, progress: bool = True,
                  grid_cache: str = "") -> Path:
    """Generate the dataset of ``spec`` as folder ``out`` (atomically); returns ``out``. With
    ``grid_cache`` each house's grid, built to sample its paths, is kept there for the runs."""
    from vln.plugins.envs.rooms.language import tokenize
    from vln.plugins.envs.vlnce.episodes import VLNEpisode, write_r2r

    spec.check()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    scenes = tmp / "scenes"
    scenes.mkdir(parents=True)
    start = time.monotonic()
    try:
        jobs = _jobs(spec, scenes, grid_cache)
        results = _map(jobs, workers, progress)
        by_split = {
            split: _select(
                results, split, math.ceil(getattr(spec, f"{split}_episodes") / spec.instructions_per_path)
            )
            for split in SPLITS
        }
        vocab = sorted(
            {w for recs in by_split.values() for r in recs for t in r["instructions"] for w in tokenize(t)}
        )
        word_index = {w: i + 1 for i, w in enumerate(vocab)}  # 0 is padding, as in R2R_VLNCE
        stats: dict[str, Any] = {}
        for split, recs in by_split.items():
            wanted = getattr(spec, f"{split}_episodes")
            episodes = []
            for traj, r in enumerate(recs):
                for text in r["instructions"]:
                    if len(episodes) == wanted:
                        break
                    eid = str(len(episodes) + 1)
                    episodes.append(
                        VLNEpisode(
                            episode_id=eid,
                            instruction_id=eid,
                            instruction=text,
                            scene_id=r["scene_id"],
                            start_position=r["start_position"],
                            start_rotation=r["start_rotation"],
                            goal_position=r["goal_position"],
                            goal_radius=3.0,
                            reference_path=r["reference_path"],
                            gt_locations=r["gt_locations"],
                            gt_actions=r["gt_actions"],
                            geodesic_distance=r["geodesic_distance"],
                            trajectory_id=str(traj + 1),
                            instruction_tokens=[word_index[w] for w in tokenize(text)],
                        )
                    )
            if len(episodes) < wanted:
                raise UserError(
                    f"rooms: could only generate {len(episodes)} of {wanted} {split} episodes; "
                    f"add houses, make them larger (min_rooms), widen the path length range "
                    f"or lower goals_per_start / goal_separation"
                )
            write_r2r(
                tmp / "episodes",
                split,
                episodes,
                instruction_vocab={
                    "word_list": vocab,
                    "num_vocab": len(vocab) + 1,
                    "UNK_INDEX": 0,
                    "PAD_INDEX": 0,
                },
            )
            stats[split] = _stats(recs, episodes)
        summary = {
            "spec": asdict(spec),
            "hash": spec.digest(),
            "vocabulary_size": len(vocab),
            "splits": stats,
            "houses": {g: [j.seed for j in jobs if j.group == g] for g in ("train", "val_unseen", "test")},
        }
        from vln.io import atomic_write_json

        atomic_write_json(tmp / "dataset.json", summary)
        try:
            os.replace(tmp, out)
        except OSError:
            if not (out / "dataset.json").is_file():
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # a parallel run finished first: same bytes, keep it
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _log(f"rooms: generated {out} in {time.monotonic() - start:.1f}s")
    return out


def _select(results: list[list[dict[str, Any]]], split: str, n_paths: int) -> list[dict[str, Any]]:
    """At least ``n_paths`` paths of ``split``, whole starts taken round-robin over the houses so
    every house contributes about equally and every start keeps all its goals (deterministic: job
    order). The episode count is cut to size later, from the last start taken."""
    per_house: list[list[list[dict[str, Any]]]] = []
    for records in results:
        groups: dict[int, list[dict[str, Any]]] = {}
        for r in records:
            if r["split"] == split:
                groups.setdefault(r["start_group"], []).append(r)
        per_house.append([groups[g] for g in sorted(groups)])
    chosen: list[list[dict[str, Any]]] = [[] for _ in per_house]
    total, depth = 0, 0
    while total < n_paths and any(depth < len(h) for h in per_house):
        for i, house in enumerate(per_house):
            if depth < len(house) and total < n_paths:
                chosen[i] += house[depth]
                total += len(house[depth])
        depth += 1
    return [r for house in chosen for r in house]


def _stats(records: list[dict[str, Any]], episodes: list[Any]) -> dict[str, Any]:
    used = {int(e.trajectory_id) - 1 for e in episodes}
    recs = [r for k, r in enumerate(records) if k in used]
    lengths = np.array([r["geodesic_distance"] for r in recs]) if recs else np.zeros(1)
    return {
        "episodes": len(episodes),
        "paths": len(recs),
        "scenes": len({r["scene_id"] for r in recs}),
        "mean_geodesic": round(float(lengths.mean()), 3),
        "min_geodesic": round(float(lengths.min()), 3),
        "max_geodesic": round(float(lengths.max()), 3),
        "crosses_door": round(float(np.mean([r["crosses_door"] for r in recs])) if recs else 0.0, 3),
        "mean_expert_steps": round(float(np.mean([len(r["gt_actions"]) for r in recs])) if recs else 0.0, 1),
    }


def _map(jobs: list[_HouseJob], workers: int, progress: bool) -> list[list[dict[str, Any]]]:
    """Runs the house jobs (in a process pool when workers > 1), results in job order."""
    from vln.progress import progress as progress_bar

    results: list[list[dict[str, Any]]] = []
    bar_context = progress_bar(len(jobs), "generating houses") if progress else nullcontext(_Quiet())
    with bar_context as bar:
        # a daemonic process (a launcher's or vector env's worker) may not start a pool of its own
        if workers <= 1 or len(jobs) == 1 or mp.current_process().daemon:
            for job in jobs:
                results.append(_run_job(job))
                bar.advance()
        else:
            import vln.plugins.envs.rooms.sampling  # noqa: F401  (imported once, inherited by forks)
            import vln.plugins.envs.vlnce.simulator  # noqa: F401

            # fork is fastest (the imports above are inherited) but not after torch has started its
            # thread pools (a run that built other components first): spawn then
            fork = os.name != "nt" and "torch" not in sys.modules
            ctx = mp.get_context("fork" if fork else "spawn")
            with ctx.Pool(min(workers, len(jobs))) as pool:
                for r in pool.imap(_run_job, jobs, chunksize=1):
                    results.append(r)
                    bar.advance()
    return results


class _Quiet:
    def advance(self, n: int = 1) -> None:
        del n

    def set(self, **fields: Any) -> None:
        del fields


def _log(message: str) -> None:
    import logging

    logging.getLogger("vln").info(message)
