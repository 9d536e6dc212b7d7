"""Word embeddings + LSTM/GRU over the instruction (VLN-CE's instruction encoder), learned or GloVe.

The per-token hidden states are the output: CMA attends over them, and Seq2Seq can read the last
valid one. The vocabulary comes from the training split, so word ids are fixed by the data.
"""

from __future__ import annotations

import gzip
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vln.errors import UserError
from vln.plugins.encoders.vocab import PAD_ID, UNK_ID, Vocabulary


class RNNInstructionEncoder(nn.Module):
    def __init__(
        self,
        vocab: Vocabulary,
        embedding: nn.Embedding,
        *,
        hidden_size: int,
        bidirectional: bool,
        rnn_type: str,
        max_length: int,
    ) -> None:
        super().__init__()
        if rnn_type.upper() not in {"LSTM", "GRU"}:
            raise UserError(f"encoder.rnn_type={rnn_type!r}: expected LSTM or GRU")
        self.vocab = vocab
        # saved with the weights, so that a checkpoint cannot meet another dataset's word ids
        self.register_buffer("vocabulary", torch.tensor([len(vocab), vocab.digest]))
        self.max_length = max_length
        self.embedding = embedding
        rnn = nn.LSTM if rnn_type.upper() == "LSTM" else nn.GRU
        self.rnn = rnn(embedding.embedding_dim, hidden_size, batch_first=True, bidirectional=bidirectional)
        self.output_size = hidden_size * (2 if bidirectional else 1)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args: Any) -> None:
        """Refuse weights whose word ids were counted on another training split.

        The vocabulary is built from the training split, most frequent word first, so a dataset
        generated with other sizes numbers its words otherwise. With as many words the embedding
        rows would load without a complaint and each word would read as another one.
        """
        key = prefix + "vocabulary"
        if key not in state_dict:  # a checkpoint from before the vocabulary was saved
            state_dict[key] = self.vocabulary
        elif not torch.equal(state_dict[key].cpu(), self.vocabulary.cpu()):
            raise UserError(
                f"the checkpoint's instruction vocabulary ({int(state_dict[key][0])} words) is not the one "
                f"this run builds from its training split ({len(self.vocab)} words): evaluate it on the "
                "dataset it was trained on (its env settings)"
            )
        super()._load_from_state_dict(state_dict, prefix, *args)

    def forward(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        ids = self.vocab.encode(list(texts), max_length=self.max_length)
        lengths = torch.tensor([len(x) for x in ids])
        tokens = torch.full((len(ids), int(lengths.max())), PAD_ID, dtype=torch.long)
        for row, x in enumerate(ids):
            tokens[row, : len(x)] = torch.tensor(x)
        device = self.embedding.weight.device
        embedded = self.embedding(tokens.to(device))
        packed = nn.utils.rnn.pack_padded_sequence(embedded, lengths, batch_first=True, enforce_sorted=False)
        output, _ = self.rnn(packed)
        features, _ = nn.utils.rnn.pad_packed_sequence(output, batch_first=True, total_length=tokens.shape[1])
        mask = torch.arange(tokens.shape[1])[None, :] < lengths[:, None]
        return features, mask.to(device)


def training_vocabulary(benchmark: Any, cfg: Any) -> Vocabulary:
    texts = [episode.instruction for episode in benchmark.episodes(benchmark.train_split)]
    if not texts:
        raise UserError(
            f"{benchmark.name}: split '{benchmark.train_split}' has no episodes to build "
            "the instruction vocabulary from"
        )
    return Vocabulary.build(texts, min_count=cfg.min_count, max_size=cfg.max_vocab)


def build_lstm(cfg: Any, *, benchmark: Any) -> RNNInstructionEncoder:
    vocab = training_vocabulary(benchmark, cfg)
    embedding = nn.Embedding(len(vocab), cfg.embedding_size, padding_idx=PAD_ID)
    return RNNInstructionEncoder(
        vocab,
        embedding,
        hidden_size=cfg.hidden_size,
        bidirectional=cfg.bidirectional,
        rnn_type=cfg.rnn_type,
        max_length=cfg.max_length,
    )


def build_glove(cfg: Any, *, benchmark: Any) -> RNNInstructionEncoder:
    vocab = training_vocabulary(benchmark, cfg)
    vectors = load_glove(Path(cfg.path).expanduser() if cfg.path else None, vocab.words)
    embedding = nn.Embedding.from_pretrained(torch.from_numpy(vectors), freeze=cfg.freeze, padding_idx=PAD_ID)
    return RNNInstructionEncoder(
        vocab,
        embedding,
        hidden_size=cfg.hidden_size,
        bidirectional=cfg.bidirectional,
        rnn_type=cfg.rnn_type,
        max_length=cfg.max_length,
    )


def _lines(path: Path) -> Iterator[str]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="utf-8") as f:
        yield from f


def load_glove(path: Path | None, words: Sequence[str]) -> np.ndarray:
    """Embedding matrix (len(words), D) from a GloVe text file (``word v1 ... vD`` per line,
    optionally gzipped). PAD is zeros; UNK and vocabulary words missing from the file get the mean
    of the vectors found, as VLN-CE does, so an unknown word sits at the centre of the space
    rather than at a random point. Only the vocabulary's lines are parsed, so the 5 GB
    Common Crawl file streams through in one pass."""
    if path is None:
        raise UserError(
            "encoder=glove needs encoder.path=/path/to/glove.6B.300d.txt (GloVe text format, "
            "from https://nlp.stanford.edu/projects/glove/)"
        )
    if not path.is_file():
        raise UserError(
            f"encoder.path={path}: GloVe file not found (GloVe text format, e.g. "
            "glove.6B.300d.txt from https://nlp.stanford.edu/projects/glove/)"
        )
    wanted = {w: i for i, w in enumerate(words) if i > UNK_ID}
    found: dict[int, np.ndarray] = {}
    dim = 0
    for number, line in enumerate(_lines(path), start=1):
        head, _, rest = line.partition(" ")
        if number == 1 and len(line.split()) == 2 and all(p.isdigit() for p in line.split()):
            continue  # a word2vec-style "count dim" header
        if head not in wanted or wanted[head] in found:
            continue
        values = rest.split()
        if dim == 0:
            dim = len(values)
        if len(values) != dim or dim == 0:
            raise UserError(f"{path}:{number}: expected {dim} values after the word, got {len(values)}")
        try:
            found[wanted[head]] = np.asarray(values, dtype=np.float32)
        except ValueError as exc:
            raise UserError(f"{path}:{number}: not a GloVe vector line ({exc})") from exc
    if not found:
        raise UserError(
            f"{path}: none of the {len(words) - 2} training-split words has a vector; "
            "is this a GloVe text file for the instructions' language?"
        )
    mean = np.mean(np.stack(list(found.values())), axis=0)
    matrix = np.tile(mean, (len(words), 1))
    matrix[PAD_ID] = 0.0
    for index, vector in found.items():
        matrix[index] = vector
    return matrix.astype(np.float32)
