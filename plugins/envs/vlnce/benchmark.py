"""``VLNCEBenchmark``: the splits of a VLN-CE dataset over a folder of scenes (``vln.interfaces.Benchmark``).

Construction is cheap: episode files are read on first use of a split and scenes are loaded only
inside the environments (each process caches the scenes it meets), so a benchmark object can be
pickled into AsyncVectorEnv workers. Other env plugins build on it, e.g. over generated data::

    VLNCEBenchmark(data / "episodes", data / "scenes",
                   settings=SimSettings.from_preset("r2r", rgb_size=(128, 128), depth_size=(128, 128),
                                                    up_axis="y"),
                   train_split="train", eval_splits=("val_seen", "val_unseen"), name="rooms")

``skip_invalid`` drops bad episodes (malformed entries, missing scenes, starts off the navigable
area) with a logged count instead of raising; checking starts loads each scene's grid once in the
calling process, so that the episode list the evaluator sees is the one the envs play.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vln.errors import UserError

from .config import SimSettings
from .episodes import EpisodeSet, VLNEpisode, available_splits, check_start, read_r2r, read_rxr
from .simulator import ACTION_NAMES

log = logging.getLogger(__name__)


class VLNCEBenchmark:
    table_metrics = ("spl", "sr", "ndtw", "pl", "ne", "os", "sdtw")
    plays_episode_index = True  # its envs play reset(options={"episode_index": i}): evaluation deals

    def __init__(self, episodes_dir: str | Path, scenes_dir: str | Path, *, dataset: str = "r2r",
                 settings: SimSettings | None = None, train_split: str = "train",
                 eval_splits: Sequence[str] = ("val_seen", "val_unseen"), roles: Sequence[str] = ("guide",),
                 languages: Sequence[str] | None = None, skip_invalid: bool = False,
                 name: str = "vlnce") -> None:
        if dataset not in ("r2r", "rxr"):
            raise UserError(f"unknown VLN-CE dataset '{dataset}'; expected r2r or rxr")
        self.episodes_dir = Path(episodes_dir)
        self.scenes_dir = Path(scenes_dir)
        if not self.episodes_dir.is_dir():
            raise UserError(f"episodes folder not found: {self.episodes_dir}")
        self.dataset = dataset
        self.settings = settings or SimSettings.from_preset("rxr" if dataset == "rxr" else "r2r")
        self.name = name
        self.train_split = train_split
        self.eval_splits = tuple(eval_splits)
        self.roles = tuple(roles)
        self.languages = tuple(languages) if languages else None
        self.skip_invalid = skip_invalid
        self.action_names = ACTION_NAMES[: self.settings.num_actions]
        self._sets: dict[str, EpisodeSet] = {}

    @property
    def splits(self) -> list[str]:
        return available_splits(self.episodes_dir, self.dataset)

    def episode_set(self, split: str) -> EpisodeSet:
        cached = self._sets.get(split)
        if cached is None:
            if self.dataset == "r2r":
                cached = read_r2r(self.episodes_dir, split, self.scenes_dir, skip_invalid=self.skip_invalid)
            else:
                cached = read_rxr(self.episodes_dir, split, self.scenes_dir, roles=self.roles,
                                  languages=self.languages, skip_invalid=self.skip_invalid)
            if self.skip_invalid:
                cached.episodes = self._navigable_starts(cached)
                if cached.skipped:
                    log.warning("%s split '%s': skipped %d invalid episode(s), first: %s", self.name, split,
                                len(cached.skipped), cached.skipped[0][1])
            if not cached.episodes:
                raise UserError(f"split '{split}' of {self.episodes_dir} has no usable episodes")
            self._sets[split] = cached
        return cached

    def _navigable_starts(self, es: EpisodeSet) -> list[VLNEpisode]:
        from .env import scene_spec
        from .simulator import load_scene

        kept = []
        for ep in es.episodes:
            try:
                check_start(ep, load_scene(scene_spec(ep, self.settings), self.settings.scene_cache).navgrid)
            except UserError as exc:
                es.skipped.append((ep.episode_id, str(exc)))
                continue
            kept.append(ep)
        return kept

    def episodes(self, split: str) -> Sequence[VLNEpisode]:
        return self.episode_set(split).episodes

    def skipped(self, split: str) -> list[tuple[str, str]]:
        """(episode id, reason) of every episode of the split left out by ``skip_invalid``."""
        return list(self.episode_set(split).skipped)

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, seed: int = 0, shuffle: bool = False,
                 render_mode: str | None = None) -> Any:
        from .env import VLNCEEnv

        return VLNCEEnv(self.episodes(split), self.settings, rank=rank, world=world, seed=seed,
                        shuffle=shuffle, skip_invalid=self.skip_invalid, render_mode=render_mode)
