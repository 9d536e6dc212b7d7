"""Precomputed instruction features read from npz files in the RxR layout (RxR-Habitat's BERT
features, or a directory written by a frozen ``bert``/``roberta`` encoder).

Every file the benchmark needs is checked when the encoder is built, so a missing one fails the
run at start, naming the instruction, instead of hours into training.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from vln.errors import UserError
from vln.plugins.encoders.featurefiles import (
    UNKNOWN_SPLIT,
    InstructionIndex,
    file_name,
    load_features,
    text_hash,
)
from vln.plugins.encoders.padding import pad_sequences


class PrecomputedFeaturesEncoder(nn.Module):
    def __init__(
        self, directory: str, *, index: InstructionIndex, feature_size: int, max_length: int, projection: int
    ) -> None:
        super().__init__()
        self.directory, self.index = directory, index
        self.feature_size, self.max_length = feature_size, max_length
        self.projection = nn.Linear(feature_size, projection) if projection > 0 else None
        self.output_size = projection if projection > 0 else feature_size
        self.register_buffer("_device_probe", torch.zeros(0), persistent=False)

    def path(self, text: str) -> Path:
        key = self.index.key(text)
        directory = self.directory.format(split=key.split if key is not None else UNKNOWN_SPLIT)
        return Path(directory).expanduser() / file_name(text, key)

    def check(self) -> None:
        missing = [t for t in self.index.texts() if not self.path(t).is_file()]
        if missing:
            raise UserError(
                f"encoder=features: {len(missing)} of {len(self.index)} instruction feature files "
                f"are missing, first {self._describe(missing[0])}"
            )

    def _describe(self, text: str) -> str:
        key = self.index.key(text)
        who = (
            f"instruction_id {key.instruction_id} ({key.split})" if key is not None else f"text {text[:60]!r}"
        )
        return f"{who}: {self.path(text)}"

    def load(self, text: str) -> torch.Tensor:
        if text == "":
            return torch.zeros(0, self.feature_size)
        path = self.path(text)
        if not path.is_file():
            raise UserError(f"encoder=features: no feature file for {self._describe(text)}")
        features, recorded = load_features(path)
        if recorded is not None and recorded != text_hash(text):
            raise UserError(f"{path}: written for a different instruction text than {self._describe(text)}")
        if features.shape[1] != self.feature_size:
            raise UserError(
                f"{path}: features are {features.shape[1]}-d, encoder.feature_size={self.feature_size}"
            )
        return torch.from_numpy(features[: self.max_length])

    def forward(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        features, mask = pad_sequences([self.load(t) for t in texts], device=self._device_probe.device)
        if self.projection is not None:
            features = self.projection(features) * mask.unsqueeze(-1)
        return features, mask


def build_features(cfg: Any, *, benchmark: Any) -> PrecomputedFeaturesEncoder:
    if not cfg.dir:
        raise UserError(
            "encoder=features needs encoder.dir=/path/to/text_features (may contain {split}, "
            "e.g. data/RxR_VLNCE_v0/text_features/rxr_{split})"
        )
    encoder = PrecomputedFeaturesEncoder(
        cfg.dir,
        index=InstructionIndex.from_benchmark(benchmark),
        feature_size=cfg.feature_size,
        max_length=cfg.max_length,
        projection=cfg.projection,
    )
    encoder.check()
    return encoder
