"""Instruction feature files in the RxR layout: ``{split}/{id:06}_{lang}_text_features.npz``.

Encoders only see instruction texts, but RxR names feature files by split, instruction id and
language, so ``InstructionIndex`` maps every text of a benchmark back to them. Ids only need to
be unique within a split (the embedded benchmark numbers each split from 1), as in RxR-Habitat's
``rxr_{split}`` folders. Texts without a usable numeric id (unseen texts, string ids, an id two
texts share) are named by a hash of the text instead, so one directory can hold both. Every
file written here also stores the hash of its text, so a cache shared by two benchmarks whose
ids collide is detected instead of serving the wrong features.
"""

from __future__ import annotations

import hashlib
import io
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from vln.errors import UserError
from vln.io import atomic_write_bytes

SUFFIX = "_text_features.npz"
UNKNOWN_LANGUAGE = "und"  # ISO 639-2 "undetermined", for texts no benchmark episode carries
UNKNOWN_SPLIT = "unknown"


def text_hash(text: str) -> str:
    return hashlib.sha1(text.encode("utf-8")).hexdigest()[:16]


def language_code(language: str | None) -> str:
    """RxR files use the language without region: ``en-IN`` -> ``en``. R2R-style episodes carry
    no language and are English."""
    return (language or "en").split("-")[0]


@dataclass(frozen=True)
class InstructionKey:
    instruction_id: str
    language: str
    split: str
    numbered: bool = True  # False when another text of the split has the same id


def file_name(text: str, key: InstructionKey | None) -> str:
    language = key.language if key is not None else UNKNOWN_LANGUAGE
    if key is not None and key.numbered and key.instruction_id.isdigit():
        return f"{int(key.instruction_id):06}_{language}{SUFFIX}"
    return f"{text_hash(text)}_{language}{SUFFIX}"


def relative_path(text: str, key: InstructionKey | None) -> Path:
    return Path(key.split if key is not None else UNKNOWN_SPLIT) / file_name(text, key)


class InstructionIndex:
    """Text -> (instruction id, language, split) over the train and eval splits of a benchmark.

    The first occurrence wins: a text repeated across episodes (R2R-style duplicates) has the
    same features whichever id names it.
    """

    def __init__(self, keys: dict[str, InstructionKey]) -> None:
        self._keys = keys

    @classmethod
    def from_benchmark(cls, benchmark: Any) -> InstructionIndex:
        keys: dict[str, InstructionKey] = {}
        owner: dict[tuple[str, str], str] = {}  # (split, id) -> the text that id names
        splits = [benchmark.train_split, *[s for s in benchmark.eval_splits if s != benchmark.train_split]]
        for split in splits:
            for episode in benchmark.episodes(split):
                text, iid = episode.instruction, str(episode.instruction_id)
                if text in keys:
                    continue
                key = InstructionKey(iid, language_code(getattr(episode, "language", None)), split)
                first = owner.setdefault((split, iid), text)
                if first != text:  # one id, two texts: neither may own the numbered file name
                    keys[first] = replace(keys[first], numbered=False)
                    key = replace(key, numbered=False)
                keys[text] = key
        return cls(keys)

    def key(self, text: str) -> InstructionKey | None:
        return self._keys.get(text)

    def texts(self) -> list[str]:
        return list(self._keys)

    def __len__(self) -> int:
        return len(self._keys)


def save_features(path: Path, text: str, tokens: Sequence[str], features: np.ndarray) -> None:
    """Atomic, so a run killed mid-write never leaves a torn file that later runs would trust."""
    buffer = io.BytesIO()
    np.savez(
        buffer,
        tokens=np.asarray(list(tokens), dtype=str),
        features=features.astype(np.float32),
        text_sha1=np.asarray(text_hash(text)),
    )
    atomic_write_bytes(path, buffer.getvalue())


def load_features(path: Path) -> tuple[np.ndarray, str | None]:
    """Features (L, D) with trailing all-zero rows dropped (some feature dumps are stored padded
    to 512 rows), and the text hash when the file records one."""
    try:
        with np.load(path) as data:
            features = np.asarray(data["features"], dtype=np.float32)
            recorded = str(data["text_sha1"]) if "text_sha1" in data.files else None
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise UserError(f"{path}: not a readable text-feature npz with a 'features' array ({exc})") from exc
    if features.ndim != 2:
        raise UserError(f"{path}: 'features' must be (tokens, dim), got shape {features.shape}")
    nonzero = np.flatnonzero(np.abs(features).sum(axis=1) > 0)
    length = int(nonzero[-1]) + 1 if nonzero.size else 0
    return features[:length], recorded
