"""What the thesis-sweep tests share: a tiny embedded benchmark, tiny local BERT / RoBERTa
checkpoints (built and saved here, never downloaded), the overrides that shrink every thesis row
to seconds, and the real `vln` command run in a subprocess.

The tiny budget keeps the experiments' own choices (encoder, policy, aux tasks, profile) and only
shrinks sizes, so a passing sweep means every row composes, trains, evaluates and lands in the
table exactly as the full-size sweep does.
"""

from __future__ import annotations

import csv
import io
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

EXPERIMENTS = ("aux", "aux_no_adp", "aux_progress", "aux_roberta", "baseline", "oracle", "random", "roberta",
               "roberta_ft", "starter", "stop")

# A 3-house benchmark (1 train, 1 val_unseen, 1 test) with short paths: generation ~5 s of CPU.
TINY_ENV = {
    "train_houses": 1, "val_unseen_houses": 1, "test_houses": 1, "train_episodes": 6, "val_seen_episodes": 3,
    "val_unseen_episodes": 3, "test_episodes": 3, "instructions_per_path": 1, "min_rooms": 4, "max_rooms": 4,
    "min_path_length": 4.0, "max_path_length": 10.0, "max_steps": 100, "goals_per_start": 1, "workers": 1,
}
TINY_BUDGET = [
    *(f"env.{k}={v}" for k, v in TINY_ENV.items()),
    "env.resolution=36",  # the smallest image SimpleCNN takes
    "profile.trainer.num_episodes=2", "profile.trainer.epochs=1", "profile.trainer.batch_size=2",
    "eval.max_episodes=2",
    "profile.mlm.steps=2", "profile.mlm.batch_size=2",
    "profile.cma.hidden_size=16", "profile.cma.instruction_hidden_size=8", "profile.cma.visual_size=8",
    "visual.channels=[4,4,4]",
]


def tiny_rooms(data_dir: Path) -> Path:
    """Generate the tiny benchmark once under ``data_dir`` (runs then find it by its hash)."""
    from vln.plugins.envs.rooms import RoomsConfig, generate

    return generate(RoomsConfig(**TINY_ENV), data_dir, progress=False)


def instructions(dataset: Path) -> list[str]:
    import gzip
    import json

    texts = []
    for path in sorted((dataset / "episodes").glob("*/*.json.gz")):
        if not path.name.endswith("_gt.json.gz"):
            with gzip.open(path, "rt", encoding="utf-8") as f:
                texts += [e["instruction"]["instruction_text"] for e in json.load(f)["episodes"]]
    return texts


def _words(texts: list[str]) -> list[str]:
    import re

    return sorted({w for t in texts for w in re.findall(r"\w+|[^\w\s]", t.lower())})


def tiny_bert(out: Path, texts: list[str]) -> Path:
    """A 2-layer, 32-d BERT with a WordPiece vocabulary of the benchmark's words."""
    import torch
    from transformers import BertConfig, BertForMaskedLM, BertTokenizer

    pieces = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *_words(texts)]
    tokenizer = BertTokenizer(vocab={p: i for i, p in enumerate(pieces)}, do_lower_case=True,
                              model_max_length=128)
    torch.manual_seed(0)
    config = BertConfig(vocab_size=len(tokenizer), hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                        intermediate_size=64, max_position_embeddings=128)
    BertForMaskedLM(config).save_pretrained(out)
    tokenizer.save_pretrained(out)
    return out


def tiny_roberta(out: Path, texts: list[str]) -> Path:
    """A 2-layer, 32-d RoBERTa with a byte-level BPE trained on the benchmark's instructions: what
    ``encoder.model=untrained`` builds, tiny; made once under ``out`` and reused."""
    from vln.plugins.encoders.untrained import UntrainedSpec, untrained_roberta

    spec = UntrainedSpec(vocab_size=400, layers=2, hidden=32, heads=2, intermediate=64, max_length=128)
    return untrained_roberta(texts, out, spec)


def vln(*args: str, cwd: Path, env: dict[str, str], timeout: float = 900) -> subprocess.CompletedProcess[str]:
    """The real ``vln`` command. ``env`` adds to a clean environment: no wandb network, an empty
    Hugging Face cache (so a model only exists if a test saved it), no inherited thesis variables."""
    base = {k: v for k, v in os.environ.items()
            if k not in {"VLN_ROBERTA", "VLN_BERT", "VLN_STARTER_CHECKPOINT", "VLN_RXR_ROOT"}}
    full = {**base, "WANDB_MODE": "disabled", "HF_HOME": str(cwd / "hf-home"), "HF_HUB_OFFLINE": "1",
            "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
            **env}
    return subprocess.run([sys.executable, "-m", "vln.cli", *args], cwd=cwd, env=full, capture_output=True,
                          text=True, timeout=timeout)


def table_rows(csv_text: str) -> dict[str, dict[str, Any]]:
    """``vln table --format csv`` output by configuration label (published-only rows by their
    reference label)."""
    rows = list(csv.DictReader(io.StringIO(csv_text)))
    return {r["configuration"] or f"published: {r['thesis_row']}": r for r in rows}


def thesis_world(base: Path) -> dict[str, Path]:
    """The tiny benchmark and models under ``base`` (pytest's session temp dir), made once per
    session whichever test module asks first: generation and model files are reused if present."""
    world = {"root": base, "data": base / "data", "cache": base / "cache", "bert": base / "tiny-bert"}
    dataset = tiny_rooms(world["data"])
    texts = instructions(dataset)
    if not (world["bert"] / "config.json").is_file():
        tiny_bert(world["bert"], texts)
    world["roberta"] = tiny_roberta(base / "tiny-roberta", texts)
    return world


def world_env(world: dict[str, Path], **extra: str) -> dict[str, str]:
    return {"VLN_DATA_DIR": str(world["data"]), "VLN_CACHE_DIR": str(world["cache"]), **extra}


# Rows that fail without a RoBERTa or starter checkpoint, beside two that need neither.
FAILING_SWEEP = ("thesis/baseline", "thesis/roberta", "thesis/starter", "thesis/stop")
_sweeps: dict[Path, subprocess.CompletedProcess[str]] = {}


def sweep_with_failures(world: dict[str, Path]) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """One seed of FAILING_SWEEP with no RoBERTa (VLN_ROBERTA unset, an empty Hugging Face cache)
    and no starter checkpoint, logged locally and to offline wandb; run once per session for the
    table test and the wandb test."""
    sweep = world["root"] / "sweep-with-failures"
    if sweep not in _sweeps:
        _sweeps[sweep] = vln(
            "run", "-m", "experiment=" + ",".join(FAILING_SWEEP), "logger=[local,wandb]",
            f"profile.bert_model={world['bert']}", f"hydra.sweep.dir={sweep}", *TINY_BUDGET,
            cwd=world["root"], env=world_env(world, WANDB_MODE="offline", WANDB_SILENT="true"))
    return sweep, _sweeps[sweep]
