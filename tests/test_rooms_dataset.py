"""The generated rooms dataset: splits, paths, determinism, atomic caching, read back by the simulator."""

from __future__ import annotations

import gzip
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from rooms_helpers import TINY, tiny_config, tiny_dataset  # noqa: F401  (fixture)

from vln.errors import UserError
from vln.plugins.envs.rooms import RoomsConfig, generate, make_benchmark
from vln.plugins.envs.rooms import dataset as dataset_module
from vln.plugins.envs.rooms.dataset import GenerationSpec, dataset_dir, spec_from_config
from vln.plugins.envs.rooms.house import House, load_sidecar

SPLITS = ("train", "val_seen", "val_unseen", "test")


def _episodes(root: Path, split: str) -> list[dict]:
    with gzip.open(root / "episodes" / split / f"{split}.json.gz", "rt") as f:
        return json.load(f)["episodes"]


def _gt(root: Path, split: str) -> dict:
    with gzip.open(root / "episodes" / split / f"{split}_gt.json.gz", "rt") as f:
        return json.load(f)


def _rooms_of(root: Path, scene_id: str) -> House:
    return House.from_sidecar(load_sidecar(root / "scenes" / scene_id))


def test_split_sizes_and_scene_sets(tiny_dataset):  # noqa: F811
    scenes = {}
    for split in SPLITS:
        eps = _episodes(tiny_dataset, split)
        assert len(eps) == TINY[f"{split}_episodes"]
        scenes[split] = {e["scene_id"] for e in eps}
    assert scenes["val_seen"] <= {f"train_{i:03d}.glb" for i in range(TINY["train_houses"])}
    assert scenes["train"] == {f"train_{i:03d}.glb" for i in range(TINY["train_houses"])}
    for a, b in (("train", "val_unseen"), ("train", "test"), ("val_unseen", "test")):
        assert not scenes[a] & scenes[b]
    # val_seen: train houses, but never a train start/goal pair
    train_pairs = {
        (
            e["scene_id"],
            tuple(np.round(e["start_position"], 1)),
            tuple(np.round(e["goals"][0]["position"], 1)),
        )
        for e in _episodes(tiny_dataset, "train")
    }
    for e in _episodes(tiny_dataset, "val_seen"):
        key = (
            e["scene_id"],
            tuple(np.round(e["start_position"], 1)),
            tuple(np.round(e["goals"][0]["position"], 1)),
        )
        assert key not in train_pairs


def test_paths_lengths_doorways_and_dense_reference(tiny_dataset):  # noqa: F811
    spec = spec_from_config(tiny_config())
    crossing = total = 0
    for split in SPLITS:
        gt = _gt(tiny_dataset, split)
        for e in _episodes(tiny_dataset, split):
            geo = e["info"]["geodesic_distance"]
            assert spec.min_path_length <= geo <= spec.max_path_length
            ref = np.array(e["reference_path"])
            assert np.allclose(ref[0], e["start_position"], atol=0.06)
            assert np.allclose(ref[-1], e["goals"][0]["position"], atol=0.06)
            assert geo <= np.linalg.norm(np.diff(ref, axis=0), axis=1).sum() * 1.05  # near-geodesic reference
            locations = np.array(gt[str(e["episode_id"])]["locations"])
            steps = np.linalg.norm(np.diff(locations, axis=0), axis=1)
            assert np.all(steps <= 0.25 + 1e-3) and np.median(steps) > 0.2  # ~0.25 m apart (VLN-CE _gt)
            actions = gt[str(e["episode_id"])]["actions"]
            assert actions[-1] == 0 and 0 not in actions[:-1]
            assert actions.count(1) == len(locations) - 1 == gt[str(e["episode_id"])]["forward_steps"]
            assert np.linalg.norm(locations[-1] - np.array(e["goals"][0]["position"])) <= 0.5 + 1e-6
            house = _rooms_of(tiny_dataset, e["scene_id"])
            start_room, goal_room = house.room_at(np.array([e["start_position"], e["goals"][0]["position"]]))
            crossing += start_room != goal_room
            total += 1
    assert crossing >= 0.8 * total


def test_goals_of_one_start_cannot_be_told_apart_without_the_instruction(tiny_dataset):  # noqa: F811
    """No point lies within the success radius of two goals of one start (geodesic on the sim's
    grid), so a blind agent succeeds on at most 1/goals_per_start of a start's episodes."""
    from vln.plugins.envs.vlnce.simulator import SceneSpec, load_scene

    spec = spec_from_config(tiny_config())
    by_start = defaultdict(set)
    for split in SPLITS:
        for e in _episodes(tiny_dataset, split):
            by_start[(split, e["scene_id"], tuple(e["start_position"]))].add(tuple(e["goals"][0]["position"]))
    full = [k for k, goals in by_start.items() if len(goals) == spec.goals_per_start]
    assert len(full) >= 0.7 * len(by_start)  # only a split's last start may be cut short
    for (_, scene, _), goals in by_start.items():
        grid = load_scene(SceneSpec(str(tiny_dataset / "scenes" / scene), "y")).navgrid
        g = [np.array(p) for p in goals]
        for i in range(len(g)):
            for j in range(i + 1, len(g)):
                assert grid.geodesic_distance(g[i], g[j]) >= spec.goal_separation - 1e-6


def test_instructions_name_the_goal_and_vary(tiny_dataset):  # noqa: F811
    eps = _episodes(tiny_dataset, "train")
    by_traj = defaultdict(list)
    for e in eps:
        by_traj[e["trajectory_id"]].append(e["instruction"]["instruction_text"])
        tokens = e["instruction"]["instruction_tokens"]
        assert tokens and all(t > 0 for t in tokens)
    assert all(len(set(texts)) == len(texts) for texts in by_traj.values())  # distinct phrasings of a path
    assert sum(len(t) == 3 for t in by_traj.values()) >= len(by_traj) - 1
    with gzip.open(tiny_dataset / "episodes" / "train" / "train.json.gz", "rt") as f:
        vocab = json.load(f)["instruction_vocab"]
    assert vocab["num_vocab"] == len(vocab["word_list"]) + 1
    summary = json.loads((tiny_dataset / "dataset.json").read_text())
    assert summary["vocabulary_size"] == len(vocab["word_list"]) >= 150


def test_read_back_by_the_simulator_benchmark_and_expert_succeeds(tiny_dataset):  # noqa: F811
    """The sim's reader loads every split; its own expert finishes every val episode; STOP fails.
    The reward settings reach the simulator and leave the dataset (its hash) as it was."""
    cfg = OmegaConf.structured(tiny_config())
    cfg.scene_cache, cfg.reward, cfg.success_reward = 3, "ndtw", 0.0
    bench = make_benchmark(cfg, seed=0, data_dir=tiny_dataset.parent)
    assert bench.name == "rooms" and bench.eval_splits == ("val_seen", "val_unseen")
    settings = bench.settings
    assert (settings.scene_cache, settings.reward, settings.success_reward) == (3, "ndtw", 0.0)
    assert bench.root == tiny_dataset and bench.summary["hash"] == tiny_dataset.name.split("-")[1]
    for split in SPLITS:
        assert len(bench.episodes(split)) == TINY[f"{split}_episodes"]
    for split in ("val_seen", "val_unseen"):
        env = bench.make_env(split)
        sr, stop_sr = [], []
        for _ in range(len(bench.episodes(split))):
            obs, info = env.reset()
            assert obs["rgb"].shape == (64, 64, 3) and obs["depth"].shape == (64, 64, 1)
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(info["expert_action"])
                done = term or trunc
            sr.append(info["metrics"]["sr"])
        for _ in range(3):
            env.reset()
            *_, info = env.step(0)
            stop_sr.append(info["metrics"]["sr"])
        assert np.mean(sr) >= 0.99 and max(stop_sr) == 0.0


def test_same_config_same_bytes_whatever_the_worker_count(tiny_dataset, tmp_path, monkeypatch):  # noqa: F811
    """Also with a grid cache: the grids the generation built go there, not into the dataset, and
    the environments of a run read them instead of building them again."""
    from vln.plugins.envs.vlnce.navgrid import NavGrid
    from vln.plugins.envs.vlnce.simulator import clear_scene_cache

    again = generate(tiny_config(workers=2), tmp_path / "data", progress=False,
                     grid_cache=str(tmp_path / "grids"))
    assert again.name == tiny_dataset.name  # the folder is named by the config's hash
    files = sorted(p.relative_to(tiny_dataset) for p in tiny_dataset.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    for rel in files:
        assert (tiny_dataset / rel).read_bytes() == (again / rel).read_bytes(), rel
    houses = sorted(p.stem for p in (again / "scenes").rglob("*.glb"))
    assert sorted(p.stem.rsplit("-", 1)[0] for p in (tmp_path / "grids").glob("*.npz")) == houses
    clear_scene_cache()
    monkeypatch.setattr(NavGrid, "from_mesh", classmethod(lambda *a, **k: pytest.fail("grid built again")))
    bench = make_benchmark(OmegaConf.structured(tiny_config()), data_dir=tmp_path / "data",
                           cache_dir=tmp_path)
    bench.make_env("val_unseen").reset(seed=0)
    clear_scene_cache()


def test_existing_dataset_is_reused(tiny_dataset, monkeypatch):  # noqa: F811
    def fail(*_, **__):
        raise AssertionError("regenerated an existing dataset")

    monkeypatch.setattr(dataset_module, "generate_into", fail)
    assert dataset_module.ensure(spec_from_config(tiny_config()), tiny_dataset.parent) == tiny_dataset


def test_a_killed_generation_leaves_no_dataset(tmp_path, monkeypatch):
    calls = []

    def dies(job):
        calls.append(job)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(job)

    real = dataset_module._run_job
    monkeypatch.setattr(dataset_module, "_run_job", dies)
    cfg = tiny_config(
        train_houses=1,
        val_unseen_houses=1,
        test_houses=1,
        train_episodes=3,
        val_seen_episodes=3,
        val_unseen_episodes=3,
        test_episodes=3,
    )
    with pytest.raises(KeyboardInterrupt):
        generate(cfg, tmp_path, progress=False)
    assert list(tmp_path.iterdir()) == []  # neither the dataset nor its temporary folder


def test_hash_covers_generation_settings_only():
    base = spec_from_config(RoomsConfig())
    assert spec_from_config(RoomsConfig(resolution=128, hfov=79.0, scene_cache=100)).digest() == base.digest()
    for change in ({"seed": 1}, {"train_episodes": 10}, {"max_path_length": 12.0}, {"agent_radius": 0.18}):
        assert spec_from_config(RoomsConfig(**change)).digest() != base.digest(), change
    assert dataset_dir(Path("/d"), base) == Path(f"/d/rooms-{base.digest()}")


@pytest.mark.parametrize(
    "bad",
    [
        {"min_path_length": 9.0, "max_path_length": 8.0},
        {"train_houses": 0},
        {"instructions_per_path": 0},
        {"min_rooms": 6, "max_rooms": 5},
        {"val_seen_episodes": -1},
    ],
)
def test_bad_config_is_a_user_error(bad):
    with pytest.raises(UserError):
        spec_from_config(RoomsConfig(**bad))


def test_plugin_registers_without_heavy_imports():
    code = (
        "import sys, vln.plugins.envs.rooms as r; "
        "bad = [m for m in ('torch', 'numpy', 'trimesh', 'gymnasium') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    from vln.plugin_manager import load

    component = load().get("envs", "rooms")
    assert component.config is RoomsConfig and component.factory is make_benchmark
    assert set(GenerationSpec.__dataclass_fields__) - {"version", "path_clearance"} <= set(
        RoomsConfig.__dataclass_fields__
    )
