"""lstm / glove instruction encoders and the training-split vocabulary."""

from __future__ import annotations

import gzip
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from vln import plugin_manager
from vln.errors import UserError
from vln.plugins.encoders import GloveEncoderConfig, LSTMEncoderConfig
from vln.plugins.encoders.rnn import build_glove, build_lstm
from vln.plugins.encoders.vocab import PAD_ID, UNK_ID, Vocabulary, tokenize

TRAIN = ["Walk past the table, and stop at the door.", "Turn left at the door and stop.", "Go up the stairs!"]


@dataclass
class Episode:
    episode_id: str
    instruction_id: str
    instruction: str


class Benchmark:
    name = "fake"
    train_split = "train"
    eval_splits = ("val_seen",)

    def __init__(self, train: list[str] = TRAIN) -> None:
        self.train = [Episode(str(i), str(i), t) for i, t in enumerate(train)]

    def episodes(self, split: str) -> list[Episode]:
        return self.train if split == "train" else []


def test_tokenize_and_vocabulary_are_deterministic() -> None:
    assert tokenize("Walk past the table, and STOP.") == ["walk", "past", "the", "table", "and", "stop"]
    vocab = Vocabulary.build(TRAIN)
    assert vocab.words[:2] == ("<pad>", "<unk>") and (PAD_ID, UNK_ID) == (0, 1)
    assert vocab.words[2:6] == ("the", "and", "at", "door")  # by count, then alphabetical
    assert Vocabulary.build(list(reversed(TRAIN))) == vocab
    assert len(Vocabulary.build(TRAIN, min_count=2)) == 2 + 5  # the, and, at, door, stop
    assert len(Vocabulary.build(TRAIN, max_size=4)) == 4
    ids = vocab.encode(["the purple door", ""], max_length=2)
    assert ids == [[vocab.index["the"], UNK_ID], [UNK_ID]]


def _lstm(**overrides: object) -> object:
    return OmegaConf.merge(OmegaConf.structured(LSTMEncoderConfig), overrides)


def test_lstm_shapes_masks_and_padding_invariance() -> None:
    torch.manual_seed(0)
    encoder = build_lstm(_lstm(), benchmark=Benchmark())
    assert encoder.output_size == 256 and encoder.embedding.embedding_dim == 50
    texts = ["go up the stairs", "walk past the table and stop at the door", ""]
    features, mask = encoder(texts)
    assert features.shape == (3, 9, 256) and mask.dtype == torch.bool
    assert mask.sum(1).tolist() == [4, 9, 1]
    assert not features[~mask].any()
    alone, _ = encoder(texts[:1])  # packing: padding must not leak into the valid steps
    torch.testing.assert_close(alone[0], features[0, :4], rtol=0, atol=1e-6)


def test_lstm_unidirectional_gru_and_truncation() -> None:
    encoder = build_lstm(
        _lstm(bidirectional=False, rnn_type="GRU", hidden_size=16, max_length=3), benchmark=Benchmark()
    )
    features, mask = encoder(["walk past the table and stop"])
    assert encoder.output_size == 16 and features.shape == (1, 3, 16) and mask.all()
    with pytest.raises(UserError, match="rnn_type"):
        build_lstm(_lstm(rnn_type="transformer"), benchmark=Benchmark())


def test_lstm_is_deterministic_per_seed_and_trains() -> None:
    outputs = []
    for seed in (0, 0, 1):
        torch.manual_seed(seed)
        outputs.append(build_lstm(_lstm(), benchmark=Benchmark())(TRAIN)[0])
    assert torch.equal(outputs[0], outputs[1]) and not torch.allclose(outputs[0], outputs[2])
    encoder = build_lstm(_lstm(), benchmark=Benchmark())
    features, mask = encoder(TRAIN)
    features[mask].sum().backward()
    assert encoder.embedding.weight.grad is not None and encoder.embedding.weight.grad[2:].abs().sum() > 0
    assert not encoder.embedding.weight.grad[PAD_ID].any()


def test_weights_load_only_where_the_words_have_the_same_ids(tmp_path: Path) -> None:
    from vln.checkpoints import load_checkpoint, save_checkpoint

    trained = build_lstm(_lstm(), benchmark=Benchmark())
    save_checkpoint(tmp_path / "ckpt", {"encoder": trained.state_dict()})
    state = load_checkpoint(tmp_path / "ckpt")["encoder"]
    again = build_lstm(_lstm(), benchmark=Benchmark(list(reversed(TRAIN))))  # the same split
    again.load_state_dict(state)
    assert torch.equal(again.embedding.weight, trained.embedding.weight)
    # as many words, counted otherwise ("stop" moves to the front): the tensors' shapes agree
    other = build_lstm(_lstm(), benchmark=Benchmark([*TRAIN, "stop stop"]))
    assert len(other.vocab) == len(trained.vocab) and other.vocab != trained.vocab
    with pytest.raises(UserError, match=r"checkpoint's instruction vocabulary \(\d+ words\) is not"):
        other.load_state_dict(state)
    older = {k: v for k, v in state.items() if k != "vocabulary"}  # saved before the vocabulary was
    again.load_state_dict(older)


def test_lstm_needs_training_instructions() -> None:
    with pytest.raises(UserError, match="no episodes"):
        build_lstm(_lstm(), benchmark=Benchmark(train=[]))


def _write_glove(path: Path, rows: dict[str, list[float]], header: str | None = None) -> Path:
    lines = ([header] if header else []) + [" ".join([w, *map(str, v)]) for w, v in rows.items()]
    text = "\n".join(lines) + "\n"
    if path.suffix == ".gz":
        with gzip.open(path, "wt") as f:
            f.write(text)
    else:
        path.write_text(text)
    return path


GLOVE = {"the": [1.0, 0.0, 0.0], "door": [0.0, 2.0, 0.0], "stop": [0.0, 0.0, 3.0], "zebra": [9.0, 9.0, 9.0]}


@pytest.mark.parametrize("name", ["glove.3d.txt", "glove.3d.txt.gz"])
def test_glove_embeddings_from_file(tmp_path: Path, name: str) -> None:
    path = _write_glove(tmp_path / name, GLOVE, header="4 3" if name.endswith("gz") else None)
    cfg = OmegaConf.merge(OmegaConf.structured(GloveEncoderConfig), {"path": str(path), "hidden_size": 8})
    encoder = build_glove(cfg, benchmark=Benchmark())
    weight = encoder.embedding.weight
    index = encoder.vocab.index
    mean = np.mean([GLOVE["the"], GLOVE["door"], GLOVE["stop"]], axis=0)  # found vocabulary words only
    assert weight.shape == (len(encoder.vocab), 3) and not weight.requires_grad
    assert weight[PAD_ID].abs().sum() == 0
    np.testing.assert_allclose(weight[UNK_ID].numpy(), mean)
    np.testing.assert_allclose(weight[index["door"]].numpy(), GLOVE["door"])
    np.testing.assert_allclose(weight[index["walk"]].numpy(), mean)  # in the vocabulary, not in GloVe
    assert "zebra" not in index
    features, mask = encoder(["stop at the door"])
    assert features.shape == (1, 4, 16) and mask.all()


def test_glove_can_be_fine_tuned(tmp_path: Path) -> None:
    path = _write_glove(tmp_path / "g.txt", GLOVE)
    cfg = OmegaConf.merge(OmegaConf.structured(GloveEncoderConfig), {"path": str(path), "freeze": False})
    assert build_glove(cfg, benchmark=Benchmark()).embedding.weight.requires_grad


def test_glove_errors(tmp_path: Path) -> None:
    cfg = OmegaConf.structured(GloveEncoderConfig)
    with pytest.raises(UserError, match="needs encoder.path"):
        build_glove(cfg, benchmark=Benchmark())
    with pytest.raises(UserError, match="GloVe file not found"):
        build_glove(OmegaConf.merge(cfg, {"path": str(tmp_path / "absent.txt")}), benchmark=Benchmark())
    bad = tmp_path / "bad.txt"
    bad.write_text("the 1 2 3\ndoor 1 2\n")
    with pytest.raises(UserError, match=r"bad.txt:2: expected 3 values"):
        build_glove(OmegaConf.merge(cfg, {"path": str(bad)}), benchmark=Benchmark())
    foreign = _write_glove(tmp_path / "foreign.txt", {"zebra": [1.0, 2.0]})
    with pytest.raises(UserError, match="none of the"):
        build_glove(OmegaConf.merge(cfg, {"path": str(foreign)}), benchmark=Benchmark())


def test_built_through_the_registry(tmp_path: Path) -> None:
    component = plugin_manager.load().get("instruction_encoders", "lstm")
    cfg = OmegaConf.structured(component.config)
    encoder = component.build(cfg, benchmark=Benchmark(), cache_dir=tmp_path)
    features, mask = encoder(TRAIN[:2])
    assert features.shape[-1] == encoder.output_size and mask.shape == features.shape[:2]
