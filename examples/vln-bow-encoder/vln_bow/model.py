"""The encoder itself; imported only when a run builds it."""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence

import torch
from torch import nn

_WORD = re.compile(r"[a-z]+|\d+")


def tokenize(text: str) -> list[str]:
    return _WORD.findall(text.lower())


class BagOfWords(nn.Module):
    """Per-token embeddings (B, L, D) and mask, so attention-based policies can attend over them."""

    def __init__(self, texts: Sequence[str], embedding_size: int = 32, max_vocab: int = 5000) -> None:
        super().__init__()
        counts = Counter(w for t in texts for w in tokenize(t))
        words = sorted(counts, key=lambda w: (-counts[w], w))[: max_vocab - 2]
        self.vocab = {w: i + 2 for i, w in enumerate(words)}  # 0 = PAD, 1 = UNK
        self.embedding = nn.Embedding(len(self.vocab) + 2, embedding_size, padding_idx=0)
        self.output_size = embedding_size

    def forward(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        ids = [[self.vocab.get(w, 1) for w in tokenize(t)] or [1] for t in texts]
        length = max(len(i) for i in ids)
        padded = torch.zeros(len(ids), length, dtype=torch.long)
        for row, seq in enumerate(ids):
            padded[row, : len(seq)] = torch.tensor(seq)
        return self.embedding(padded), padded != 0
