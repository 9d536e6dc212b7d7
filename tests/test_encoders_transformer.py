"""bert / roberta instruction encoders: tiny local checkpoints (never downloaded), the frozen
feature cache, fine-tuning, MLM fine-tuning and its reuse, and the real packaged MiniLM."""

from __future__ import annotations

import json
import multiprocessing
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from vln.errors import UserError
from vln.plugins.encoders import (
    BertEncoderConfig,
    FeaturesEncoderConfig,
    RobertaEncoderConfig,
    find_packaged_minilm,
)
from vln.plugins.encoders import mlm as mlm_module
from vln.plugins.encoders.features import build_features
from vln.plugins.encoders.transformer import build_transformer
from vln.plugins.encoders.untrained import UntrainedSpec, untrained_roberta

TRAIN = [
    "walk past the table and stop at the door",
    "turn left and go up the stairs",
    "exit the bedroom and wait by the sofa",
    "go straight down the hall then turn right",
]
VAL = ["stop next to the kitchen sink", "turn right at the lamp and stop"]


@dataclass
class Episode:
    episode_id: str
    instruction_id: str
    instruction: str


class Benchmark:
    name = "fake"
    train_split = "train"
    eval_splits = ("val_seen",)

    def __init__(self, train: list[str] = TRAIN, val: list[str] = VAL, ids: list[str] | None = None) -> None:
        texts = train + val
        ids = ids or [str(i + 3) for i in range(len(texts))]
        self._splits = {
            "train": [Episode(str(i), ids[i], t) for i, t in enumerate(train)],
            "val_seen": [Episode(str(i), ids[len(train) + i], t) for i, t in enumerate(val)],
        }

    def episodes(self, split: str) -> list[Episode]:
        return self._splits[split]


def _words() -> list[str]:
    return sorted({w for t in TRAIN + VAL for w in t.split()})


@pytest.fixture(scope="module")
def tiny_bert(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import BertConfig, BertForMaskedLM, BertTokenizer

    out = tmp_path_factory.mktemp("tiny-bert")
    pieces = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *_words(), "##s"]  # a WordPiece vocabulary
    tokenizer = BertTokenizer(
        vocab={p: i for i, p in enumerate(pieces)}, do_lower_case=True, model_max_length=64
    )
    torch.manual_seed(0)
    config = BertConfig(
        vocab_size=len(tokenizer),
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        intermediate_size=64,
        max_position_embeddings=64,
    )
    BertForMaskedLM(config).save_pretrained(out)
    tokenizer.save_pretrained(out)
    return out


@pytest.fixture(scope="module")
def tiny_roberta(tmp_path_factory: pytest.TempPathFactory) -> Path:
    spec = UntrainedSpec(vocab_size=300, layers=2, hidden=32, heads=2, intermediate=64, max_length=64)
    return untrained_roberta(TRAIN, tmp_path_factory.mktemp("tiny-roberta"), spec)


def _cfg(model: Path | str, roberta: bool = False, **overrides: object) -> object:
    cfg = OmegaConf.structured(RobertaEncoderConfig if roberta else BertEncoderConfig)
    cfg.model = str(model)
    return OmegaConf.merge(cfg, overrides)


def _reference(model_dir: Path, texts: list[str]) -> list[np.ndarray]:
    from transformers import AutoModel, AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(model_dir)
    model = AutoModel.from_pretrained(model_dir).eval()
    out = []
    for text in texts:
        with torch.no_grad():
            out.append(model(**tokenizer(text, return_tensors="pt")).last_hidden_state[0].numpy())
    return out


def test_frozen_features_are_the_last_layer_and_cached_in_rxr_layout(tiny_bert: Path, tmp_path: Path) -> None:
    encoder = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)
    files = sorted(str(p.relative_to(encoder.feature_dir)) for p in encoder.feature_dir.rglob("*"))
    assert files == [
        "train",
        *[f"train/{i:06}_en_text_features.npz" for i in range(3, 7)],
        "val_seen",
        *[f"val_seen/{i:06}_en_text_features.npz" for i in range(7, 9)],
    ]
    assert encoder.feature_dir.parent == tmp_path / "text_features"
    with np.load(encoder.feature_dir / "train" / "000003_en_text_features.npz") as data:
        assert list(data["tokens"][:3]) == ["[CLS]", "walk", "past"] and data["tokens"][-1] == "[SEP]"
        assert data["features"].shape == (len(TRAIN[0].split()) + 2, 32)

    features, mask = encoder([TRAIN[0], VAL[1]])
    assert encoder.output_size == 32 and features.shape == (2, 11, 32)
    assert mask.dtype == torch.bool and mask.sum(1).tolist() == [
        len(TRAIN[0].split()) + 2,
        len(VAL[1].split()) + 2,
    ]
    for row, ref in enumerate(_reference(tiny_bert, [TRAIN[0], VAL[1]])):
        np.testing.assert_allclose(features[row, : len(ref)].numpy(), ref, atol=1e-5)
        assert not features[row, len(ref) :].any()
    assert not list(encoder.parameters())  # nothing trainable, nothing in checkpoints
    assert list(encoder.state_dict()) == []


def test_second_encoder_reads_the_cache_without_loading_the_model(
    tiny_bert: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    first = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)
    expected, _ = first(TRAIN[:2])

    def no_model(*args: object, **kwargs: object) -> None:
        raise AssertionError("the transformer was loaded although every feature is cached")

    monkeypatch.setattr("vln.plugins.encoders.transformer.load_pretrained", no_model)
    second = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)
    features, _ = second(TRAIN[:2])
    assert torch.equal(features, expected)


def test_unknown_texts_and_string_ids_are_keyed_by_text_hash(tiny_bert: Path, tmp_path: Path) -> None:
    ids = [f"ep-{i}" for i in range(6)]
    encoder = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(ids=ids), cache_dir=tmp_path)
    names = sorted(p.name for p in encoder.feature_dir.rglob("*.npz"))
    assert len(names) == 6 and all(len(n.split("_")[0]) == 16 for n in names)
    features, mask = encoder(["walk to the sofa", ""])
    assert mask.sum(1).tolist() == [6, 2]  # [CLS] [SEP] for the blank instruction
    unknown = sorted(p.name for p in (encoder.feature_dir / "unknown").iterdir())
    assert len(unknown) == 2 and all("_und_" in n for n in unknown)


def test_ids_need_only_be_unique_within_a_split(
    tiny_bert: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    per_split = build_transformer(
        _cfg(tiny_bert), benchmark=Benchmark(ids=["1", "2", "3", "4", "1", "2"]), cache_dir=tmp_path
    )
    assert (per_split.feature_dir / "val_seen" / "000001_en_text_features.npz").is_file()
    assert (per_split.feature_dir / "train" / "000001_en_text_features.npz").is_file()
    per_split(TRAIN + VAL)
    assert "another instruction text" not in caplog.text
    shared = build_transformer(
        _cfg(tiny_bert),
        benchmark=Benchmark(ids=["1", "1", "3", "4", "5", "6"]),
        cache_dir=tmp_path / "shared",
    )
    names = sorted(p.name for p in (shared.feature_dir / "train").iterdir())
    assert "000003_en_text_features.npz" in names and "000001_en_text_features.npz" not in names
    assert len(names) == 4  # the two texts sharing id 1 are named by their hashes


def test_a_cache_file_of_another_text_is_recomputed(tiny_bert: Path, tmp_path: Path) -> None:
    encoder = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)
    good, _ = encoder([TRAIN[0]])
    other = build_transformer(
        _cfg(tiny_bert, memory_cache=0, precompute=False),
        benchmark=Benchmark(train=["a totally different text here"] + TRAIN[1:]),
        cache_dir=tmp_path,
    )
    assert other.feature_path("a totally different text here") == encoder.feature_path(TRAIN[0])
    features, mask = other(["a totally different text here"])
    assert mask.sum() == 7  # its own 5 words (as UNK) + 2, not TRAIN[0]'s 11 tokens
    fresh = build_transformer(
        _cfg(tiny_bert, memory_cache=0, precompute=False), benchmark=Benchmark(), cache_dir=tmp_path
    )
    again, _ = fresh([TRAIN[0]])  # the overwritten file is detected in turn
    torch.testing.assert_close(good, again, atol=1e-5, rtol=0)


def test_projection_and_finetune_mode(tiny_bert: Path, tmp_path: Path) -> None:
    torch.manual_seed(0)
    frozen = build_transformer(_cfg(tiny_bert, projection=8), benchmark=Benchmark(), cache_dir=tmp_path)
    features, mask = frozen(TRAIN[:2])
    assert frozen.output_size == 8 and features.shape[-1] == 8
    assert not features[~mask].any()
    assert set(frozen.state_dict()) == {"projection.weight", "projection.bias"}

    torch.manual_seed(0)
    tuned = build_transformer(
        _cfg(tiny_bert, mode="finetune"), benchmark=Benchmark(), cache_dir=tmp_path / "ft"
    )
    assert not (tmp_path / "ft").exists()  # nothing cached when trained end to end
    tuned.train()
    features, mask = tuned(TRAIN[:3])
    assert features.shape == (3, 11, 32) and mask.sum(1).tolist() == [11, 9, 10]
    (features * mask.unsqueeze(-1)).pow(2).mean().backward()
    embeddings = tuned.transformer.embeddings.word_embeddings.weight
    assert embeddings.grad is not None and embeddings.grad.abs().sum() > 0
    assert any(k.startswith("transformer.") for k in tuned.state_dict())


def test_finetuned_weights_train_at_the_encoders_own_learning_rate(tiny_bert: Path, tmp_path: Path) -> None:
    from vln.plugins.trainers.optimizer import adam

    def groups(**cfg: object) -> list[tuple[float, int]]:
        encoder = build_transformer(_cfg(tiny_bert, mode="finetune", projection=8, **cfg),
                                    benchmark=Benchmark(), cache_dir=tmp_path)
        optimizer = adam([encoder], 1e-3, "test")
        return sorted((g["lr"], sum(p.numel() for p in g["params"])) for g in optimizer.param_groups)

    transformer = groups()[0][1]
    assert groups() == [(5e-5, transformer), (1e-3, 32 * 8 + 8)]  # the projection trains from scratch
    assert groups(lr=0.0) == [(1e-3, transformer + 32 * 8 + 8)]


def test_roberta_frozen_and_finetune(tiny_roberta: Path, tmp_path: Path) -> None:
    encoder = build_transformer(_cfg(tiny_roberta, roberta=True), benchmark=Benchmark(), cache_dir=tmp_path)
    features, mask = encoder(TRAIN[:2] + VAL[:1])
    assert features.shape[0] == 3 and features.shape[-1] == 32
    with np.load(encoder.feature_dir / "train" / "000003_en_text_features.npz") as data:
        assert data["tokens"][0] == "<s>" and data["tokens"][-1] == "</s>"
    for row, ref in enumerate(_reference(tiny_roberta, TRAIN[:2] + VAL[:1])):
        assert int(mask[row].sum()) == len(ref)
        np.testing.assert_allclose(features[row, : len(ref)].numpy(), ref, atol=1e-5)
    tuned = build_transformer(
        _cfg(tiny_roberta, roberta=True, mode="finetune"), benchmark=Benchmark(), cache_dir=tmp_path
    )
    tuned_features, _ = tuned.eval()(TRAIN[:2] + VAL[:1])
    torch.testing.assert_close(tuned_features * mask.unsqueeze(-1), features, atol=1e-5, rtol=0)


def test_truncation_respects_the_position_table(tiny_roberta: Path, tmp_path: Path) -> None:
    long_text = " ".join(["walk past the table"] * 40)
    encoder = build_transformer(
        _cfg(tiny_roberta, roberta=True, precompute=False, max_length=512),
        benchmark=Benchmark(),
        cache_dir=tmp_path,
    )
    _, mask = encoder([long_text])
    assert int(mask.sum()) == 64  # tokenizer's 64 (66 positions minus RoBERTa's offset of 2)


def _weights(model_dir: Path) -> dict[str, torch.Tensor]:
    from safetensors.torch import load_file

    return load_file(str(model_dir / "model.safetensors"))


def test_mlm_finetune_changes_weights_and_is_reused(
    tiny_bert: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _cfg(tiny_bert, mlm={"steps": 4, "lr": 1e-2, "batch_size": 4})
    torch.manual_seed(0)
    encoder = build_transformer(cfg, benchmark=Benchmark(), cache_dir=tmp_path)
    after_first = torch.rand(1)
    tuned_dir = encoder.model_dir
    assert tuned_dir.parent == tmp_path / "mlm" and (tuned_dir / "model.safetensors").is_file()
    record = json.loads((tuned_dir / "mlm.json").read_text())
    assert record["settings"]["steps"] == 4 and record["steps_with_loss"] >= 1
    assert [p.name for p in (tmp_path / "mlm").iterdir()] == [tuned_dir.name]  # no temporary left
    base, tuned = _weights(tiny_bert), _weights(tuned_dir)
    key = "bert.encoder.layer.0.attention.self.query.weight"
    assert not torch.allclose(base[key], tuned[key])
    base_features = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)(TRAIN[:1])[
        0
    ]
    assert not torch.allclose(encoder(TRAIN[:1])[0], base_features)

    def no_training(*args: object, **kwargs: object) -> None:
        raise AssertionError("MLM fine-tuning ran again for identical model, data and settings")

    monkeypatch.setattr(mlm_module, "_train", no_training)
    torch.manual_seed(0)
    again = build_transformer(cfg, benchmark=Benchmark(), cache_dir=tmp_path)
    assert again.model_dir == tuned_dir
    assert torch.equal(torch.rand(1), after_first)  # the run's RNG stream does not depend on the cache
    monkeypatch.undo()

    changed_data = build_transformer(cfg, benchmark=Benchmark(train=TRAIN[:3]), cache_dir=tmp_path)
    changed_lr = build_transformer(
        OmegaConf.merge(cfg, {"mlm": {"lr": 1e-3}}), benchmark=Benchmark(), cache_dir=tmp_path
    )
    assert len({tuned_dir, changed_data.model_dir, changed_lr.model_dir}) == 3


def test_mlm_is_deterministic_also_in_launcher_workers(
    tiny_roberta: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _cfg(tiny_roberta, roberta=True, precompute=False, mlm={"steps": 3, "lr": 1e-2, "batch_size": 2})
    first = build_transformer(cfg, benchmark=Benchmark(), cache_dir=tmp_path / "a").model_dir
    # Hydra's joblib / submitit launchers run jobs in worker processes, not "MainProcess".
    monkeypatch.setattr(multiprocessing.current_process(), "name", "LokyProcess-1")
    second = build_transformer(cfg, benchmark=Benchmark(), cache_dir=tmp_path / "b").model_dir
    assert second == tmp_path / "b" / "mlm" / first.name
    a, b = _weights(first), _weights(second)
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_errors(tiny_bert: Path, tmp_path: Path) -> None:
    with pytest.raises(UserError, match=r"no-such-model-xyz.*save_pretrained"):
        build_transformer(_cfg("no-such-model-xyz"), benchmark=Benchmark(), cache_dir=tmp_path)
    with pytest.raises(UserError, match="directory not found"):
        build_transformer(_cfg(tmp_path / "absent"), benchmark=Benchmark(), cache_dir=tmp_path)
    with pytest.raises(UserError, match="no config.json"):
        build_transformer(_cfg(tmp_path), benchmark=Benchmark(), cache_dir=tmp_path)
    with pytest.raises(UserError, match="encoder.mode='train'"):
        build_transformer(_cfg(tiny_bert, mode="train"), benchmark=Benchmark(), cache_dir=tmp_path)
    with pytest.raises(UserError, match="mask_prob"):
        build_transformer(
            _cfg(tiny_bert, mlm={"steps": 1, "mask_prob": 1.5}), benchmark=Benchmark(), cache_dir=tmp_path
        )


def test_features_encoder_reads_a_frozen_cache(tiny_bert: Path, tmp_path: Path) -> None:
    frozen = build_transformer(_cfg(tiny_bert), benchmark=Benchmark(), cache_dir=tmp_path)
    cfg = OmegaConf.merge(
        OmegaConf.structured(FeaturesEncoderConfig),
        {"dir": str(frozen.feature_dir / "{split}"), "feature_size": 32},
    )
    features = build_features(cfg, benchmark=Benchmark())
    texts = [VAL[0], TRAIN[2]]
    assert all(torch.equal(a, b) for a, b in zip(features(texts), frozen(texts), strict=True))


def test_real_pretrained_minilm_offline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    model_dir = find_packaged_minilm()
    similar = ["walk past the table and stop at the door", "go past the table and wait by the door"]
    unrelated = ["the stock market fell sharply on tuesday"]
    bench = Benchmark(train=similar, val=unrelated)
    encoder = build_transformer(_cfg(model_dir, batch_size=8), benchmark=bench, cache_dir=tmp_path)
    assert encoder.output_size == 384
    features, mask = encoder(similar + unrelated)
    mean = (features * mask.unsqueeze(-1)).sum(1) / mask.sum(1, keepdim=True)
    mean = torch.nn.functional.normalize(mean, dim=-1)
    close, far = float(mean[0] @ mean[1]), float(mean[0] @ mean[2])
    assert close > 0.8 and far < 0.3 and close - far > 0.5


def test_untrained_roberta_is_explicit_cached_and_sized_like_minilm(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from transformers import AutoConfig, AutoTokenizer

    with caplog.at_level("WARNING", logger="vln"):
        encoder = build_transformer(
            _cfg("untrained", roberta=True), benchmark=Benchmark(), cache_dir=tmp_path, family="roberta"
        )
    assert "randomly initialised RoBERTa" in caplog.text
    features, mask = encoder(VAL)
    assert features.shape[-1] == 384 and bool(mask.any())
    (built,) = (tmp_path / "untrained-roberta").iterdir()
    config = AutoConfig.from_pretrained(built)
    assert (config.model_type, config.num_hidden_layers, config.hidden_size) == ("roberta", 6, 384)
    tokens = AutoTokenizer.from_pretrained(built).tokenize(TRAIN[0])
    assert "<unk>" not in tokens and len(tokens) < len(TRAIN[0])  # merges learnt from the instructions
    assert untrained_roberta(TRAIN, tmp_path) == built  # same texts: reused, not rebuilt
    assert untrained_roberta(VAL, tmp_path) != built
    with pytest.raises(UserError, match="use it with encoder=roberta"):
        build_transformer(_cfg("untrained"), benchmark=Benchmark(), cache_dir=tmp_path)
