"""A tiny rooms dataset shared by the rooms tests: generated once per session under pytest's basetemp."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import pytest

from vln.plugins.envs.rooms import RoomsConfig

TINY = dict(
    train_houses=2,
    val_unseen_houses=1,
    test_houses=1,
    train_episodes=36,
    val_seen_episodes=9,
    val_unseen_episodes=18,
    test_episodes=9,
    workers=1,
)


def tiny_config(**overrides: object) -> RoomsConfig:
    return RoomsConfig(**{**TINY, **overrides})  # type: ignore[arg-type]


@lru_cache(maxsize=1)
def _generate(base: Path) -> Path:
    from vln.plugins.envs.rooms import generate

    return generate(tiny_config(), base / "rooms-tiny", progress=False)


@pytest.fixture
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _generate(tmp_path_factory.getbasetemp())
