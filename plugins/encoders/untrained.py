"""An untrained RoBERTa: a byte-level BPE learnt from the training instructions and random weights.

No pretrained RoBERTa ships on PyPI and weights are never downloaded, so without a checkpoint of
their own the thesis's RoBERTa rows cannot run on this machine. ``encoder=roberta
encoder.model=untrained`` asks, explicitly, for a RoBERTa that the run builds itself; it is never a
fallback for a missing checkpoint. Its size is the packaged MiniLM's (6 layers, 384 wide, 12
heads), so on the embedded benchmark the BERT and RoBERTa rows differ in pretraining, not in
capacity; with MLM fine-tuning (``roberta_ft``) it is pretrained on the training instructions
alone. The directory is what ``save_pretrained`` writes, cached under ``cache_dir`` by a hash of
the texts and the sizes, and written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

UNTRAINED = "untrained"
_SPECIALS = ["<s>", "<pad>", "</s>", "<unk>", "<mask>"]  # roberta's ids 0-4, in its order


@dataclass(frozen=True)
class UntrainedSpec:
    vocab_size: int = 2000  # the generated instructions use a few hundred words
    layers: int = 6
    hidden: int = 384
    heads: int = 12
    intermediate: int = 1536
    max_length: int = 512
    seed: int = 0


def untrained_roberta(texts: Sequence[str], cache_dir: Path, spec: UntrainedSpec = UntrainedSpec()) -> Path:
    """The checkpoint directory for ``texts`` and ``spec``, built on first use."""
    digest = hashlib.sha256(json.dumps([asdict(spec), sorted(set(texts))]).encode()).hexdigest()[:12]
    out = Path(cache_dir) / "untrained-roberta" / digest
    if (out / "config.json").is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{digest}-"))
    try:
        _build(sorted(set(texts)), spec, tmp)
        os.replace(tmp, out)
    except OSError:
        if not (out / "config.json").is_file():  # not another process that finished first
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _build(texts: list[str], spec: UntrainedSpec, out: Path) -> None:
    import torch
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
    from transformers import RobertaConfig, RobertaForMaskedLM, RobertaTokenizerFast

    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    bpe.decoder = decoders.ByteLevel()
    bpe.train_from_iterator(
        texts,
        trainers.BpeTrainer(
            vocab_size=spec.vocab_size,
            special_tokens=_SPECIALS,
            initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
            show_progress=False,
        ),
    )
    bpe.post_processor = processors.RobertaProcessing(("</s>", 2), ("<s>", 0))
    tokenizer = RobertaTokenizerFast(
        tokenizer_object=bpe,
        bos_token="<s>",
        eos_token="</s>",
        sep_token="</s>",
        cls_token="<s>",
        unk_token="<unk>",
        pad_token="<pad>",
        mask_token="<mask>",
        model_max_length=spec.max_length,
    )
    config = RobertaConfig(
        vocab_size=len(tokenizer),
        hidden_size=spec.hidden,
        num_hidden_layers=spec.layers,
        num_attention_heads=spec.heads,
        intermediate_size=spec.intermediate,
        max_position_embeddings=spec.max_length + 2,  # roberta's positions start after the pad id
        pad_token_id=1,
        bos_token_id=0,
        eos_token_id=2,
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(spec.seed)
        RobertaForMaskedLM(config).save_pretrained(out)
    tokenizer.save_pretrained(out)
