"""The default rooms benchmark, end to end (slow: generates it, ~1 minute on 2 idle cores)."""

from __future__ import annotations

import numpy as np
import pytest
from omegaconf import OmegaConf

from vln.plugins.envs.rooms import RoomsConfig, make_benchmark


@pytest.fixture(scope="module")
def default_benchmark(tmp_path_factory):
    return make_benchmark(
        OmegaConf.structured(RoomsConfig()), seed=0, data_dir=tmp_path_factory.mktemp("data")
    )


@pytest.mark.slow
def test_default_dataset_statistics(default_benchmark):
    summary = default_benchmark.summary
    cfg = RoomsConfig()
    assert summary["vocabulary_size"] >= 250
    for split, stats in summary["splits"].items():
        assert stats["episodes"] == getattr(cfg, f"{split}_episodes")
        assert cfg.min_path_length <= stats["min_geodesic"] and stats["max_geodesic"] <= cfg.max_path_length
        assert 6.0 <= stats["mean_geodesic"] <= 12.0 and stats["crosses_door"] >= 0.8
    assert summary["splits"]["train"]["scenes"] >= 0.8 * cfg.train_houses


@pytest.mark.slow
@pytest.mark.parametrize("split", ["val_seen", "val_unseen"])
def test_expert_reaches_the_goal_and_random_and_stop_do_not(default_benchmark, split):
    env = default_benchmark.make_env(split)
    n = len(default_benchmark.episodes(split))
    expert, stop, rand = [], [], []
    rng = np.random.default_rng(0)
    for _ in range(n):
        _, info = env.reset()
        done = False
        while not done:
            _, _, term, trunc, info = env.step(info["expert_action"])
            done = term or trunc
        expert.append(info["metrics"]["sr"])
    for _ in range(n):
        env.reset()
        *_, info = env.step(0)
        stop.append(info["metrics"]["sr"])
    for _ in range(n):
        env.reset()
        done = False
        while not done:
            _, _, term, trunc, info = env.step(int(rng.integers(4)))
            done = term or trunc
        rand.append(info["metrics"]["sr"])
    assert np.mean(expert) >= 0.99
    assert np.mean(stop) == 0.0
    assert np.mean(rand) < 0.05
