"""Shared fixtures of the blocks tests: the real corpus (skipped, saying why, where it is absent)
and hand-made episodes small enough to reason about."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vln.plugins.envs.blocks.data import BlocksEpisode

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "blocks-bisk2016"
SIDE = 0.1524

needs_data = pytest.mark.skipif(not (DATA / "devset.json.gz").is_file(),
                                reason=f"the Bisk et al. 2016 blocks corpus is not at {DATA}")


def episode(start, goal, *, block: int | None = None, text: str = "move block 1 north",
            decoration: str = "digit", eid: str = "hand:0:0") -> BlocksEpisode:
    """A hand-made episode; ``block`` defaults to the one block whose position differs."""
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    if block is None:
        block = int(np.flatnonzero(np.linalg.norm(start - goal, axis=1) > 1e-9)[0])
    return BlocksEpisode(episode_id=eid, instruction_id=eid, instruction=text, start=start, goal=goal,
                         block=block, decoration=decoration, side_length=SIDE, height=0.1)


def hand_benchmark(episodes: list[BlocksEpisode], **config):
    """A ``blocks`` benchmark over hand-made episodes (the same ones in every split)."""
    from vln.plugins.envs.blocks.env import BlocksBenchmark

    class Hand(BlocksBenchmark):
        def episodes(self, split: str) -> list[BlocksEpisode]:
            if split not in (self.train_split, *self.eval_splits):
                raise KeyError(split)
            return episodes

    return Hand(config)


def hand_episodes(n: int = 6) -> list[BlocksEpisode]:
    """Short episodes: block (i % 2) must go 0.2-0.3 north or west; the instruction says which."""
    out = []
    for i in range(n):
        start = np.array([[0.0, 0.0], [-0.6, -0.6], [0.6, -0.6]])
        goal = start.copy()
        b = i % 2
        if i % 4 < 2:
            goal[b, 0] += 0.2 + 0.1 * (i % 3 == 0)
            text = f"move block {b + 1} up"
        else:
            goal[b, 1] += 0.2
            text = f"move block {b + 1} left"
        out.append(episode(start, goal, block=b, text=text, eid=f"hand:{i}:0"))
    return out
