"""Masked-LM fine-tuning of a transformer on the training instructions (the thesis's "RoBERTa with
fine tuning"), run once and reused.

The result is a ``save_pretrained`` directory (safetensors) under ``{cache_dir}/mlm/<key>``,
where the key hashes the base checkpoint's files, the instruction texts and every setting: a
sweep over seeds or aux tasks fine-tunes once, and changing any input fine-tunes anew. The
directory appears by one atomic rename, so a killed run leaves nothing a later run would reuse.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from vln.errors import UserError
from vln.io import atomic_write_json
from vln.plugins.encoders.hub import content_key, directory_hash, load_pretrained, max_tokens
from vln.progress import progress

log = logging.getLogger("vln")
RECORD = "mlm.json"


@dataclass(frozen=True)
class MLMSettings:
    steps: int
    lr: float
    batch_size: int
    mask_prob: float
    seed: int
    max_length: int
    weight_decay: float
    grad_clip: float


def finetune_key(model_dir: Path, texts: Sequence[str], settings: MLMSettings) -> str:
    return content_key(
        directory_hash(model_dir), content_key(*texts), json.dumps(asdict(settings), sort_keys=True)
    )


def mlm_finetuned(model_dir: Path, texts: Sequence[str], settings: MLMSettings, cache_dir: Path) -> Path:
    """The fine-tuned checkpoint directory, trained now unless an identical one is cached."""
    if settings.steps <= 0 or settings.batch_size <= 0:
        raise UserError(
            f"encoder.mlm: steps ({settings.steps}) and batch_size ({settings.batch_size}) "
            "must be positive to fine-tune"
        )
    if not 0.0 < settings.mask_prob < 1.0:
        raise UserError(f"encoder.mlm.mask_prob={settings.mask_prob}: must be in (0, 1)")
    if not texts:
        raise UserError("encoder.mlm: the training split has no instructions to fine-tune on")
    out = cache_dir / "mlm" / finetune_key(model_dir, texts, settings)
    if (out / RECORD).is_file():
        log.info("MLM fine-tune reused: %s", out)
        return out
    tokenizer, model = load_pretrained(model_dir, masked_lm=True)
    if tokenizer.mask_token is None:
        raise UserError(f"{model_dir}: tokenizer has no mask token, so it cannot be MLM fine-tuned")
    losses = _train(tokenizer, model, texts, settings)
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    model.save_pretrained(tmp)
    tokenizer.save_pretrained(tmp)
    tail = max(1, len(losses) // 10)
    atomic_write_json(
        tmp / RECORD,
        {
            "base_model": str(model_dir),
            "texts": len(texts),
            "settings": asdict(settings),
            "steps_with_loss": len(losses),
            "first_loss": sum(losses[:tail]) / tail if losses else None,
            "last_loss": sum(losses[-tail:]) / tail if losses else None,
        },
    )
    try:
        os.replace(tmp, out)
    except OSError:  # another process finished the same fine-tune first: keep theirs
        if not (out / RECORD).is_file():
            raise
        shutil.rmtree(tmp, ignore_errors=True)
    log.info("MLM fine-tune saved: %s", out)
    return out


def _train(
    tokenizer: object, model: torch.nn.Module, texts: Sequence[str], settings: MLMSettings
) -> list[float]:
    """Dynamic masking: the collator draws new masks for every batch, so repeated instructions are
    seen with different masked positions (RoBERTa's recipe). Masks and dropout come from the
    global torch RNG, forked and seeded by the settings: reproducible, and the run's own stream is
    untouched. (The collator's ``seed`` argument is avoided: it refuses to run in any process
    but the main one, which is where Hydra's joblib and submitit launchers put a sweep's jobs.)"""
    from transformers import DataCollatorForLanguageModeling

    length = max_tokens(tokenizer, model.config, settings.max_length)
    encoded = tokenizer(list(texts), truncation=True, max_length=length)["input_ids"]
    collator = DataCollatorForLanguageModeling(tokenizer, mlm=True, mlm_probability=settings.mask_prob)
    optimizer = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    order_rng = torch.Generator().manual_seed(settings.seed)
    order: list[int] = []
    losses: list[float] = []
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(settings.seed)
        model.train()
        with progress(settings.steps, "MLM fine-tuning") as bar:
            for _ in range(settings.steps):
                while len(order) < settings.batch_size:
                    order += torch.randperm(len(encoded), generator=order_rng).tolist()
                picked, order = order[: settings.batch_size], order[settings.batch_size :]
                batch = collator([{"input_ids": encoded[i]} for i in picked])
                bar.advance()
                if not bool((batch["labels"] != -100).any()):
                    continue  # nothing masked in this batch: the loss would be 0/0
                loss = model(**batch).loss
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if settings.grad_clip > 0:
                    torch.nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
                optimizer.step()
                losses.append(float(loss.detach()))
                bar.set(loss=losses[-1])
    model.eval()
    return losses
