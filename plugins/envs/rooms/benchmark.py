"""``RoomsBenchmark``: the simulator's ``VLNCEBenchmark`` over one generated rooms dataset folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from vln.plugins.envs.vlnce.benchmark import VLNCEBenchmark


class RoomsBenchmark(VLNCEBenchmark):
    """Adds where the dataset lives (``root``, which ``vln data generate`` prints) and its summary."""

    def __init__(self, root: str | Path, **kwargs: Any) -> None:
        self.root = Path(root)
        super().__init__(self.root / "episodes", self.root / "scenes", name="rooms", **kwargs)

    @property
    def summary(self) -> dict[str, Any]:
        """``dataset.json``: the generation config, its hash and per-split statistics."""
        return json.loads((self.root / "dataset.json").read_text())
