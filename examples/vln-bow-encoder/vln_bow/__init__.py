"""A bag-of-words instruction encoder: word embeddings with no recurrence.

It is the smallest useful encoder, and the template for a plugin package: a torch-free config
dataclass, a factory that imports torch only when a run builds the encoder, one hook.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from vln import hookimpl


@dataclass
class BowConfig:
    embedding_size: int = 32
    max_vocab: int = 5000


def _build(cfg: Any, *, benchmark: Any, **_: Any) -> Any:
    from vln_bow.model import BagOfWords

    texts = [e.instruction for e in benchmark.episodes(benchmark.train_split)]
    return BagOfWords(texts, embedding_size=cfg.embedding_size, max_vocab=cfg.max_vocab)


@hookimpl
def register_instruction_encoders(register):
    register("bow", _build, BowConfig)
