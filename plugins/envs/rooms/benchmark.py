"""``RoomsBenchmark``: the simulator's ``VLNCEBenchmark`` over one generated rooms dataset folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vln.plugins.envs.vlnce.benchmark import VLNCEBenchmark


class RoomsBenchmark(VLNCEBenchmark):
    """Adds where the dataset lives (``root``, which ``vln data generate`` prints), its summary and,
    with ``room_label_grid`` > 0, room labels on the training split's observations
    (``labels.RoomLabels``); ``room_types`` then names their classes, else it is empty."""

    def __init__(self, root: str | Path, *, room_label_grid: int = 0, **kwargs: Any) -> None:
        self.root = Path(root)
        self.room_label_grid = int(room_label_grid)
        super().__init__(self.root / "episodes", self.root / "scenes", name="rooms", **kwargs)

    @property
    def room_types(self) -> tuple[str, ...]:
        from .house import ROOM_TYPES

        return ROOM_TYPES if self.room_label_grid else ()

    @property
    def summary(self) -> dict[str, Any]:
        """``dataset.json``: the generation config, its hash and per-split statistics."""
        return json.loads((self.root / "dataset.json").read_text())

    def make_env(self, split: str, **kwargs: Any) -> Any:
        env = super().make_env(split, **kwargs)
        if self.room_label_grid and split == self.train_split:
            from .labels import RoomLabels

            env = RoomLabels(env, self.room_label_grid)
        return env
