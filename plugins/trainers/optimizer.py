"""The trainers' Adam: every trainable parameter of the policy and its aux tasks, a group per rate."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from vln.errors import UserError


def adam(modules: Sequence[torch.nn.Module], lr: float, trainer: str) -> torch.optim.Adam:
    """Adam at ``lr``, except for the parameters of a submodule that sets its own ``learning_rate``.

    A pretrained transformer fine-tuned with the policy (``encoder.mode=finetune``) sets
    ``encoder.lr``: at the 1e-3 that trains the policy's layers from scratch, its weights would
    be overwritten within a few hundred updates. The first group is always ``lr``'s.
    """
    params = [p for module in modules for p in module.parameters() if p.requires_grad]
    if not params:
        raise UserError(f"trainer={trainer}: the policy has no trainable parameters "
                        "(stop/random/oracle are evaluated, not trained: set train=false)")
    rates = {id(p): float(sub.learning_rate) for module in modules for sub in module.modules()
             if getattr(sub, "learning_rate", 0) for p in sub.parameters()}
    groups: dict[float, list[torch.nn.Parameter]] = {lr: []}
    for p in params:
        groups.setdefault(rates.get(id(p), lr), []).append(p)
    return torch.optim.Adam([{"params": g, "lr": rate} for rate, g in groups.items() if g], lr=lr)
