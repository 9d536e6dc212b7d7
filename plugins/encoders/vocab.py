"""Word-level tokenisation and the training-split vocabulary of the recurrent encoders.

Torch-free so vocabularies can be built and inspected without loading a model.
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

PAD, UNK = "<pad>", "<unk>"
PAD_ID, UNK_ID = 0, 1  # VLN-CE's convention: 0 doubles as the padding value of packed sequences

_WORD = re.compile(r"\w+", re.UNICODE)


def tokenize(text: str) -> list[str]:
    """Lower-cased runs of word characters; punctuation carries little for navigation and would
    otherwise multiply the vocabulary (``door.`` vs ``door``)."""
    return _WORD.findall(text.lower())


@dataclass(frozen=True)
class Vocabulary:
    words: tuple[str, ...]  # index -> word; words[0] = PAD, words[1] = UNK

    @classmethod
    def build(cls, texts: Iterable[str], *, min_count: int = 1, max_size: int = 0) -> Vocabulary:
        """Most frequent words first, ties alphabetical, so the same split always gives the same
        ids whatever order its episodes come in (ids index the embedding table in checkpoints)."""
        counts = Counter(word for text in texts for word in tokenize(text))
        ranked = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
        if max_size > 0:
            ranked = ranked[: max(0, max_size - 2)]
        return cls((PAD, UNK, *ranked))

    def __len__(self) -> int:
        return len(self.words)

    @cached_property
    def digest(self) -> int:
        """63 bits of a hash of the words in id order: what a checkpoint's embedding rows mean."""
        return int.from_bytes(hashlib.sha256("\n".join(self.words).encode()).digest()[:8], "big") >> 1

    @cached_property
    def index(self) -> dict[str, int]:
        return {w: i for i, w in enumerate(self.words)}

    def encode(self, texts: Sequence[str], *, max_length: int) -> list[list[int]]:
        """Token ids per text, truncated to ``max_length``. An empty text becomes one UNK so every
        instruction has at least one real token and attention over it stays defined (the
        blanked-instruction ablation feeds empty strings)."""
        index = self.index
        out = []
        for text in texts:
            ids = [index.get(w, UNK_ID) for w in tokenize(text)][:max_length]
            out.append(ids or [UNK_ID])
        return out
