"""features instruction encoder: RxR-style npz files, zero-padded batches, clear errors."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from vln.errors import UserError
from vln.plugins.encoders import FeaturesEncoderConfig
from vln.plugins.encoders.features import build_features


@dataclass
class Episode:
    episode_id: str
    instruction_id: str
    instruction: str
    language: str


class Benchmark:
    name = "fake-rxr"
    train_split = "train"
    eval_splits = ("val_unseen",)
    splits = {
        "train": [
            Episode("1", "12", "walk to the door", "en-US"),
            Episode("2", "345", "camina hasta la puerta", "es-MX"),
        ],
        "val_unseen": [Episode("3", "7", "stop by the sofa", "en-IN")],
    }

    def episodes(self, split: str) -> list[Episode]:
        return self.splits[split]


LENGTHS = {"train": {"12": 5, "345": 3}, "val_unseen": {"7": 4}}
LANG = {"12": "en", "345": "es", "7": "en"}


def _write(root: Path, dim: int = 16, padded_to: int = 0) -> dict[str, np.ndarray]:
    """RxR-Habitat's layout: text_features/rxr_{split}/{id:06}_{lang}_text_features.npz."""
    rng = np.random.default_rng(0)
    arrays = {}
    for split, lengths in LENGTHS.items():
        folder = root / f"rxr_{split}"
        folder.mkdir(parents=True, exist_ok=True)
        for iid, n in lengths.items():
            features = rng.standard_normal((n, dim)).astype(np.float32)
            stored = (
                np.concatenate([features, np.zeros((padded_to - n, dim), np.float32)])
                if padded_to
                else features
            )
            np.savez(
                folder / f"{int(iid):06}_{LANG[iid]}_text_features.npz",
                features=stored,
                tokens=np.array(["x"] * len(stored)),
            )
            arrays[iid] = features
    return arrays


def _cfg(root: Path, **overrides: object) -> object:
    return OmegaConf.merge(
        OmegaConf.structured(FeaturesEncoderConfig),
        {"dir": str(root / "rxr_{split}"), "feature_size": 16, **overrides},
    )


@pytest.mark.parametrize("padded_to", [0, 32])
def test_reads_zero_pads_and_masks(tmp_path: Path, padded_to: int) -> None:
    arrays = _write(tmp_path, padded_to=padded_to)
    encoder = build_features(_cfg(tmp_path), benchmark=Benchmark())
    texts = ["walk to the door", "stop by the sofa", "camina hasta la puerta"]
    features, mask = encoder(texts)
    assert encoder.output_size == 16 and features.shape == (3, 5, 16)
    assert mask.sum(1).tolist() == [5, 4, 3]
    np.testing.assert_array_equal(features[1, :4].numpy(), arrays["7"])
    np.testing.assert_array_equal(features[2, :3].numpy(), arrays["345"])
    assert not features[~mask].any()
    assert list(encoder.parameters()) == []


def test_projection_truncation_and_blank(tmp_path: Path) -> None:
    _write(tmp_path)
    torch.manual_seed(0)
    encoder = build_features(_cfg(tmp_path, projection=4, max_length=2), benchmark=Benchmark())
    features, mask = encoder(["walk to the door", ""])
    assert encoder.output_size == 4 and features.shape == (2, 2, 4)
    assert mask.tolist() == [[True, True], [True, False]]  # a blank instruction is one zero token
    torch.testing.assert_close(features[1, 0], encoder.projection.bias)  # projection of a zero token
    assert not features[1, 1].any()


def test_missing_file_names_the_instruction(tmp_path: Path) -> None:
    _write(tmp_path)
    (tmp_path / "rxr_val_unseen" / "000007_en_text_features.npz").unlink()
    with pytest.raises(UserError, match=r"1 of 3 .*instruction_id 7 \(val_unseen\).*000007_en_text_features"):
        build_features(_cfg(tmp_path), benchmark=Benchmark())
    with pytest.raises(UserError, match="needs encoder.dir"):
        build_features(OmegaConf.structured(FeaturesEncoderConfig), benchmark=Benchmark())


def test_unknown_text_and_wrong_dimension(tmp_path: Path) -> None:
    _write(tmp_path, dim=8)
    encoder = build_features(_cfg(tmp_path), benchmark=Benchmark())
    with pytest.raises(UserError, match="8-d, encoder.feature_size=16"):
        encoder(["walk to the door"])
    with pytest.raises(UserError, match="no feature file for text 'never seen'"):
        encoder(["never seen"])


def test_corrupt_file(tmp_path: Path) -> None:
    _write(tmp_path)
    (tmp_path / "rxr_train" / "000012_en_text_features.npz").write_bytes(b"PK\x03\x04 truncated")
    encoder = build_features(_cfg(tmp_path), benchmark=Benchmark())
    with pytest.raises(UserError, match="000012_en_text_features.npz: not a readable"):
        encoder(["walk to the door"])
