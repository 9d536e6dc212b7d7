"""Episode files in the real R2R_VLNCE / RxR_VLNCE schemas, and every bad-input error."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
from sim_helpers import simple_room_dataset

from vln.errors import UserError
from vln.plugins.envs.vlnce.benchmark import VLNCEBenchmark
from vln.plugins.envs.vlnce.config import SimSettings
from vln.plugins.envs.vlnce.episodes import load_text_features, read_r2r, read_rxr, text_features_path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return simple_room_dataset(tmp_path_factory.mktemp("r2r"))


def _load(path):
    with gzip.open(path, "rt") as f:
        return json.load(f)


def _dump(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    with gzip.open(path, "wt") as f:
        json.dump(obj, f)


def test_writer_uses_the_r2r_vlnce_schema_and_reads_back(dataset):
    episodes_dir, scenes_dir = dataset
    raw = _load(episodes_dir / "train" / "train.json.gz")
    ep = raw["episodes"][0]
    assert isinstance(ep["episode_id"], int)
    assert set(ep) >= {"episode_id", "trajectory_id", "scene_id", "start_position", "start_rotation", "goals",
                       "instruction", "reference_path", "info"}
    assert ep["goals"][0]["radius"] == 3.0 and "instruction_text" in ep["instruction"]
    gt = _load(episodes_dir / "train" / "train_gt.json.gz")
    assert set(gt[str(ep["episode_id"])]) == {"locations", "forward_steps", "actions"}
    es = read_r2r(episodes_dir, "train", scenes_dir)
    assert len(es.episodes) == 4 and not es.skipped
    e = es.episodes[0]
    assert e.episode_id == str(ep["episode_id"]) and e.instruction_id == e.episode_id
    assert e.scene_path == str(scenes_dir / "simple_room" / "simple_room.glb")
    assert e.gt_actions[-1] == 0 and len(e.gt_locations) == 1 + e.gt_actions.count(1)
    np.testing.assert_allclose(e.start_position, ep["start_position"])


def test_rxr_roles_languages_and_text_features(tmp_path, dataset):
    episodes_dir, scenes_dir = dataset
    raw = _load(episodes_dir / "train" / "train.json.gz")
    gt = _load(episodes_dir / "train" / "train_gt.json.gz")
    root = tmp_path / "RxR_VLNCE_v0"
    for role, langs in (("guide", ["en-US", "hi-IN"]), ("follower", ["te-IN", "en-IN"])):
        eps = []
        for k, (ep, lang) in enumerate(zip(raw["episodes"][:2], langs, strict=True)):
            ep = dict(ep, instruction={"instruction_id": 7 * k + (role == "follower"), "language": lang,
                                       "instruction_text": f"{role} text {k}", "annotator_id": 3})
            eps.append(ep)
        _dump(root / "val_unseen" / f"val_unseen_{role}.json.gz", {"episodes": eps})
        _dump(root / "val_unseen" / f"val_unseen_{role}_gt.json.gz", gt)
    es = read_rxr(root, "val_unseen", scenes_dir, roles=["guide", "follower"], languages=["en-US", "en-IN"])
    assert [(e.role, e.language, e.instruction_id) for e in es.episodes] == [
        ("guide", "en-US", "0"), ("follower", "en-IN", "8")]
    everything = read_rxr(root, "val_unseen", scenes_dir, roles=["guide"], languages=None)
    assert len(everything.episodes) == 2
    path = text_features_path(root, "val_unseen", 8, "en-IN")
    assert path.name == "000008_en_text_features.npz" and path.parent.name == "rxr_val_unseen"
    path.parent.mkdir(parents=True)
    np.savez(path, tokens=np.array(["walk", "on"]), features=np.ones((2, 768), np.float32))
    tokens, features = load_text_features(root, "val_unseen", 8, "en-IN")
    assert tokens.tolist() == ["walk", "on"] and features.shape == (2, 768)
    with pytest.raises(UserError, match="000009_en_text_features.npz"):
        load_text_features(root, "val_unseen", 9, "en-US")
    with pytest.raises(UserError, match="unknown split 'train'.*available: val_unseen"):
        read_rxr(root, "train", scenes_dir)


def test_unknown_split_lists_the_known_ones(dataset):
    episodes_dir, scenes_dir = dataset
    with pytest.raises(UserError, match="unknown split 'val_unsen'.*available: train, val_seen"):
        read_r2r(episodes_dir, "val_unsen", scenes_dir)


def test_truncated_and_malformed_files(tmp_path, dataset):
    episodes_dir, scenes_dir = dataset
    good = (episodes_dir / "train" / "train.json.gz").read_bytes()
    bad = tmp_path / "eps"
    (bad / "cut").mkdir(parents=True)
    (bad / "cut" / "cut.json.gz").write_bytes(good[: len(good) // 2])
    with pytest.raises(UserError, match=r"cut\.json\.gz: malformed or truncated"):
        read_r2r(bad, "cut", scenes_dir)
    (bad / "notgz").mkdir()
    (bad / "notgz" / "notgz.json.gz").write_bytes(b'{"episodes": []}')
    with pytest.raises(UserError, match=r"notgz\.json\.gz: malformed or truncated"):
        read_r2r(bad, "notgz", scenes_dir)
    _dump(bad / "badjson" / "badjson.json.gz", [])
    with pytest.raises(UserError, match="badjson.json.gz: expected a JSON object"):
        read_r2r(bad, "badjson", scenes_dir)


def test_bad_episodes_error_or_are_skipped_with_a_count(tmp_path, dataset):
    episodes_dir, scenes_dir = dataset
    raw = _load(episodes_dir / "train" / "train.json.gz")
    gt = _load(episodes_dir / "train" / "train_gt.json.gz")
    eps = raw["episodes"]
    eps[1]["scene_id"] = "missing/nowhere.glb"
    del eps[2]["start_position"]
    eps[3]["start_position"] = [30.0, 0.15, 30.0]  # outside the room: off the navigable area
    _dump(tmp_path / "d" / "train" / "train.json.gz", raw)
    _dump(tmp_path / "d" / "train" / "train_gt.json.gz", gt)
    missing = f"scene file not found: .*nowhere.glb \\(episode {eps[1]['episode_id']} "
    with pytest.raises(UserError, match=missing):
        read_r2r(tmp_path / "d", "train", scenes_dir)
    es = read_r2r(tmp_path / "d", "train", scenes_dir, skip_invalid=True)
    assert [e.episode_id for e in es.episodes] == [str(eps[0]["episode_id"]), str(eps[3]["episode_id"])]
    assert len(es.skipped) == 2 and "start_position" in es.skipped[1][1]

    settings = SimSettings.from_preset("r2r", rgb_size=(16, 16), depth_size=(16, 16))
    strict = VLNCEBenchmark(tmp_path / "d", scenes_dir, settings=settings)
    with pytest.raises(UserError, match="scene file not found"):
        strict.episodes("train")
    lenient = VLNCEBenchmark(tmp_path / "d", scenes_dir, settings=settings, skip_invalid=True)
    assert [e.episode_id for e in lenient.episodes("train")] == [str(eps[0]["episode_id"])]
    reasons = [r for _, r in lenient.skipped("train")]
    assert len(reasons) == 3 and "off the navigable area" in reasons[2]
    assert f"episode {eps[3]['episode_id']} of" in reasons[2]

    # Without skipping, the env names the episode whose start is off the navigable area.
    del eps[1], eps[1]
    _dump(tmp_path / "e" / "train" / "train.json.gz", raw)
    _dump(tmp_path / "e" / "train" / "train_gt.json.gz", gt)
    env = VLNCEBenchmark(tmp_path / "e", scenes_dir, settings=settings).make_env("train")
    env.reset(seed=0)
    off = f"off the navigable area .*episode {eps[1]['episode_id']} of .*train.json.gz"
    with pytest.raises(UserError, match=off):
        env.reset()


def test_missing_ground_truth_entry_is_an_error(tmp_path, dataset):
    episodes_dir, scenes_dir = dataset
    raw = _load(episodes_dir / "train" / "train.json.gz")
    _dump(tmp_path / "train" / "train.json.gz", raw)
    _dump(tmp_path / "train" / "train_gt.json.gz", {})
    with pytest.raises(UserError, match="train_gt.json.gz: no ground truth for episode"):
        read_r2r(tmp_path, "train", scenes_dir)
