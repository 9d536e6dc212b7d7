"""CPC|A: action-conditioned contrastive prediction of future visual embeddings (Guo et al. 2018, as
used by Ye et al. 2020/2021).

From the belief h_t, a GRU fed the actions a_t .. a_{t+k-1} yields queries q_{t,j}; a small MLP on
[φ, q] is trained with binary cross-entropy to accept the true φ_{t+j} and reject a negative φ drawn
from another real step of the batch (another time or another episode). Neither side is detached:
the gradient shapes the belief (which must anticipate where the actions lead) and the visual
encoder (whose embeddings must be predictable and distinguishable).

Negatives are drawn among real (``valid``) steps only and never equal the positive itself; Ye's
code permutes all T·B positions, padding and the positive included.

Logs: ``pos`` and ``neg`` (the two BCE halves) and ``acc`` (how often the discriminator is right).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vln.errors import UserError
from vln.plugins.auxtasks.common import (
    ActionQuery,
    AuxTaskModule,
    action_windows,
    check_config,
    mlp,
    prepare,
    select_terms,
)
from vln.plugins.auxtasks.windows import safe_mean, subsample, window_mask


class CPCA(AuxTaskModule):
    def __init__(self, cfg: Any, *, belief_size: int, visual_size: int, num_actions: int) -> None:
        super().__init__(cfg, "cpca", belief_size=belief_size, visual_size=visual_size,
                         num_actions=num_actions, num_steps=int(cfg.num_steps))
        self.query = ActionQuery(num_actions, int(cfg.action_embed_size), belief_size)
        self.discriminator = mlp(visual_size + belief_size, int(cfg.hidden_size), 1)
        self.dropout = nn.Dropout(float(cfg.dropout))

    def loss(self, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor, valid: Tensor,
             extras: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        x = prepare(self, beliefs, visual, actions, not_done, valid, extras)
        steps, batch = x.valid.shape
        k = self.num_steps
        terms = select_terms(subsample(window_mask(x.not_done, x.valid, k), self.subsample_rate,
                                       x.generator))
        queries = self.query(x.beliefs[terms.start_t, terms.start_b],
                             action_windows(x.actions, terms.start_t, terms.start_b, k))
        query = queries[terms.term_offset, terms.term_start]  # (N, H)
        target_t = terms.start_t[terms.term_start] + terms.term_offset + 1
        target_b = terms.start_b[terms.term_start]
        positive = x.visual[target_t, target_b]
        negative = x.visual.reshape(steps * batch, -1)[
            self._negatives(x.valid, target_t * batch + target_b, x.generator)]
        pos_logit = self.discriminator(torch.cat([self.dropout(positive), query], -1)).squeeze(-1)
        neg_logit = self.discriminator(torch.cat([self.dropout(negative), query], -1)).squeeze(-1)
        pos = safe_mean(F.binary_cross_entropy_with_logits(pos_logit, torch.ones_like(pos_logit),
                                                           reduction="none"))
        neg = safe_mean(F.binary_cross_entropy_with_logits(neg_logit, torch.zeros_like(neg_logit),
                                                           reduction="none"))
        correct = torch.cat([pos_logit > 0, neg_logit < 0]).float()
        logs = {"pos": float(pos.detach()), "neg": float(neg.detach()),
                "acc": float(correct.mean()) if correct.numel() else 0.0}
        return pos + neg, logs

    @staticmethod
    def _negatives(valid: Tensor, positive_flat: Tensor, generator: torch.Generator | None) -> Tensor:
        """Flat indices of one real step per term, uniformly among the real steps other than the
        positive: shift the positive's rank among real steps by 1 .. n-1, cyclically."""
        real = valid.reshape(-1).nonzero(as_tuple=True)[0]
        count = real.numel()
        if positive_flat.numel() == 0:
            return positive_flat
        rank = torch.cumsum(valid.reshape(-1).long(), 0) - 1
        shift = torch.randint(1, count, positive_flat.shape, generator=generator,
                              device=valid.device)
        return real[(rank[positive_flat] + shift) % count]


def factory(cfg: Any, *, belief_size: int, visual_size: int, num_actions: int, **_: Any) -> CPCA:
    name = cfg.get("name", "cpca")
    check_config(name, cfg)
    if not 0.0 <= float(cfg.dropout) < 1.0:
        raise UserError(f"aux.{name}.dropout must be in [0, 1), got {cfg.dropout}")
    return CPCA(cfg, belief_size=belief_size, visual_size=visual_size, num_actions=num_actions)
