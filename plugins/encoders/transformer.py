"""BERT / RoBERTa (any transformers encoder) instruction features: last-layer token states.

``frozen``: features are computed once per instruction and cached on disk in the RxR layout, and
the transformer is dropped from memory afterwards. It is kept outside the module tree, so
checkpoints and optimisers only see the optional projection: a 700 MB BERT is not re-saved every
epoch. ``finetune``: the transformer is a submodule and trains end to end with the policy.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from vln.errors import UserError
from vln.plugins.encoders.featurefiles import (
    InstructionIndex,
    load_features,
    relative_path,
    save_features,
    text_hash,
)
from vln.plugins.encoders.hub import (
    content_key,
    directory_hash,
    load_pretrained,
    max_tokens,
    resolve_model_dir,
)
from vln.plugins.encoders.mlm import MLMSettings, mlm_finetuned
from vln.plugins.encoders.padding import pad_sequences
from vln.plugins.encoders.untrained import UNTRAINED, untrained_roberta
from vln.progress import progress

log = logging.getLogger("vln")
MODES = ("frozen", "finetune")


class _FrozenBackend:
    """Tokenizer + model for feature extraction, loaded on first need and droppable."""

    def __init__(self, model_dir: Path, max_length: int) -> None:
        self.model_dir, self.max_length = model_dir, max_length
        self._loaded: tuple[Any, Any] | None = None

    def encode(self, texts: Sequence[str], device: torch.device) -> list[tuple[list[str], np.ndarray]]:
        if self._loaded is None:
            tokenizer, model = load_pretrained(self.model_dir)
            self._loaded = tokenizer, model.eval()
        tokenizer, model = self._loaded
        model.to(device)
        inputs = tokenizer(
            list(texts),
            padding=True,
            truncation=True,
            max_length=max_tokens(tokenizer, model.config, self.max_length),
            return_tensors="pt",
        )
        with torch.no_grad():
            hidden = model(**{k: v.to(device) for k, v in inputs.items()}).last_hidden_state.float().cpu()
        out = []
        for row, (ids, attention) in enumerate(
            zip(inputs["input_ids"], inputs["attention_mask"], strict=True)
        ):
            n = int(attention.sum())
            out.append((tokenizer.convert_ids_to_tokens(ids[:n].tolist()), hidden[row, :n].numpy()))
        return out

    def release(self) -> None:
        self._loaded = None


class TransformerInstructionEncoder(nn.Module):
    def __init__(
        self,
        model_dir: Path,
        *,
        mode: str,
        max_length: int,
        projection: int,
        cache_dir: Path,
        index: InstructionIndex,
        batch_size: int,
        memory_cache: int,
        lr: float = 0.0,
    ) -> None:
        super().__init__()
        if mode not in MODES:
            raise UserError(f"encoder.mode={mode!r}: expected one of {', '.join(MODES)}")
        from transformers import AutoConfig

        self.mode, self.max_length, self.batch_size = mode, max_length, batch_size
        self.model_dir = model_dir
        self.index = index
        hidden = AutoConfig.from_pretrained(
            model_dir, local_files_only=True, trust_remote_code=False
        ).hidden_size
        if mode == "finetune":
            self.tokenizer, self.transformer = load_pretrained(model_dir)
            self._length = max_tokens(self.tokenizer, self.transformer.config, max_length)
            # pretrained weights are fine-tuned at ~5e-5, where the policy from scratch takes 1e-3
            self.transformer.learning_rate = lr
        else:
            self._backend = _FrozenBackend(model_dir, max_length)
            self.feature_dir = (
                cache_dir / "text_features" / content_key(directory_hash(model_dir), str(max_length))
            )
            self._memory: OrderedDict[str, torch.Tensor] = OrderedDict()
            self._memory_size = memory_cache
            # Tells frozen extraction which device the policy moved this module to.
            self.register_buffer("_device_probe", torch.zeros(0), persistent=False)
        self.projection = nn.Linear(hidden, projection) if projection > 0 else None
        self.output_size = projection if projection > 0 else hidden

    def forward(self, texts: Sequence[str]) -> tuple[torch.Tensor, torch.Tensor]:
        texts = list(texts)
        if self.mode == "finetune":
            device = next(self.transformer.parameters()).device
            inputs = self.tokenizer(
                texts, padding=True, truncation=True, max_length=self._length, return_tensors="pt"
            )
            features = self.transformer(**{k: v.to(device) for k, v in inputs.items()}).last_hidden_state
            mask = inputs["attention_mask"].to(device).bool()
        else:
            rows = self.cached_features(texts)
            features, mask = pad_sequences([rows[t] for t in texts], device=self._device_probe.device)
        if self.projection is not None:
            features = self.projection(features) * mask.unsqueeze(-1)
        return features, mask

    # --- frozen mode -------------------------------------------------------------------------

    def feature_path(self, text: str) -> Path:
        return self.feature_dir / relative_path(text, self.index.key(text))

    def cached_features(self, texts: Sequence[str]) -> dict[str, torch.Tensor]:
        """Features (L, D) per distinct text: memory, then disk, then the transformer (whose
        result is written to disk). A file recorded for another text is recomputed."""
        found: dict[str, torch.Tensor] = {}
        missing = []
        for text in dict.fromkeys(texts):
            if text in self._memory:
                self._memory.move_to_end(text)
                found[text] = self._memory[text]
                continue
            path = self.feature_path(text)
            if path.is_file():
                features, recorded = load_features(path)
                if recorded is None or recorded == text_hash(text):
                    found[text] = self._remember(text, torch.from_numpy(features))
                    continue
                log.warning("%s was written for another instruction text; recomputing", path)
            missing.append(text)
        for start in range(0, len(missing), self.batch_size):
            found.update(self._compute(missing[start : start + self.batch_size]))
        return found

    def precompute(self, texts: Sequence[str]) -> int:
        """Fill the disk cache for ``texts`` (a progress bar for the long first run), then free the
        transformer. Returns how many were computed."""
        todo = [t for t in dict.fromkeys(texts) if not self.feature_path(t).is_file()]
        todo.sort(key=len)  # similar lengths per batch: less padding
        if todo:
            with progress(len(todo), f"instruction features ({'/'.join(self.model_dir.parts[-2:])})") as bar:
                for start in range(0, len(todo), self.batch_size):
                    batch = todo[start : start + self.batch_size]
                    self._compute(batch, remember=False)
                    bar.advance(len(batch))
        self._backend.release()
        return len(todo)

    def _compute(self, texts: Sequence[str], *, remember: bool = True) -> dict[str, torch.Tensor]:
        out = {}
        for text, (tokens, features) in zip(
            texts, self._backend.encode(texts, self._device_probe.device), strict=True
        ):
            save_features(self.feature_path(text), text, tokens, features)
            tensor = torch.from_numpy(features)
            out[text] = self._remember(text, tensor) if remember else tensor
        return out

    def _remember(self, text: str, features: torch.Tensor) -> torch.Tensor:
        if self._memory_size > 0:
            self._memory[text] = features
            while len(self._memory) > self._memory_size:
                self._memory.popitem(last=False)
        return features


def build_transformer(
    cfg: Any, *, benchmark: Any, cache_dir: Path, family: str = "bert"
) -> TransformerInstructionEncoder:
    """``family``: the encoder group (bert | roberta); any checkpoint loads under either, but only
    a RoBERTa can be built untrained."""
    texts = [episode.instruction for episode in benchmark.episodes(benchmark.train_split)]
    if cfg.model == UNTRAINED:
        if family != "roberta":
            raise UserError(f"encoder.model={UNTRAINED} builds a RoBERTa: use it with encoder=roberta")
        model_dir = untrained_roberta(texts, Path(cache_dir))
        log.warning(
            "encoder.model=%s: a randomly initialised RoBERTa (BPE from %d training instructions), "
            "not a pretrained one: %s",
            UNTRAINED,
            len(texts),
            model_dir,
        )
    else:
        model_dir = resolve_model_dir(cfg.model)
    if cfg.mlm.steps > 0:
        settings = MLMSettings(
            steps=cfg.mlm.steps,
            lr=cfg.mlm.lr,
            batch_size=cfg.mlm.batch_size,
            mask_prob=cfg.mlm.mask_prob,
            seed=cfg.mlm.seed,
            max_length=cfg.max_length,
            weight_decay=cfg.mlm.weight_decay,
            grad_clip=cfg.mlm.grad_clip,
        )
        model_dir = mlm_finetuned(model_dir, texts, settings, Path(cache_dir))
    index = InstructionIndex.from_benchmark(benchmark)
    encoder = TransformerInstructionEncoder(
        model_dir,
        mode=cfg.mode,
        max_length=cfg.max_length,
        projection=cfg.projection,
        cache_dir=Path(cache_dir),
        index=index,
        batch_size=cfg.batch_size,
        memory_cache=cfg.memory_cache,
        lr=cfg.lr,
    )
    if cfg.mode == "frozen" and cfg.precompute:
        encoder.precompute(index.texts())
    return encoder
