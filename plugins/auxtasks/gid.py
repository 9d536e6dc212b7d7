"""GID: generalised inverse dynamics (Ye et al. 2021): which k actions led from step t to step t+k?

A linear layer of [h_t, φ_t, φ_{t+k}] gives the initial state of a small GRU that is teacher-forced
on a_t .. a_{t+k-2}; a linear head reads a_t .. a_{t+k-1} off the initial state and each GRU output
(cross-entropy). Knowing the start, the goal frame and the first actions taken, the belief must
make the rest of a short trajectory easy to decode.

Only windows t .. t+k inside one episode count (``full_window_mask``); each of the k action terms
of a window is kept with probability ``subsample_rate``.

Logs: ``acc`` (fraction of kept action terms predicted right).
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vln.plugins.auxtasks.common import (
    AuxTaskModule,
    action_windows,
    check_config,
    prepare,
    select_terms,
)
from vln.plugins.auxtasks.windows import full_window_mask, safe_mean, subsample


class GID(AuxTaskModule):
    def __init__(self, cfg: Any, *, belief_size: int, visual_size: int, num_actions: int) -> None:
        super().__init__(cfg, "gid", belief_size=belief_size, visual_size=visual_size,
                         num_actions=num_actions, num_steps=int(cfg.num_steps))
        hidden = int(cfg.hidden_size)
        self.initial = nn.Linear(belief_size + 2 * visual_size, hidden)
        self.embed = nn.Embedding(num_actions + 1, int(cfg.action_embed_size))
        self.gru = nn.GRU(int(cfg.action_embed_size), hidden)
        self.head = nn.Linear(hidden, num_actions)

    def loss(self, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor, valid: Tensor,
             extras: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        x = prepare(self, beliefs, visual, actions, not_done, valid, extras)
        k = self.num_steps
        windows = full_window_mask(x.not_done, x.valid, k)
        terms = select_terms(subsample(windows[:, None, :].expand(-1, k, -1), self.subsample_rate,
                                       x.generator))
        t, b = terms.start_t, terms.start_b
        start = self.initial(torch.cat([x.beliefs[t, b], x.visual[t, b], x.visual[t + k, b]], -1))
        taken = action_windows(x.actions, t, b, k)  # (S, k)
        states = [start.unsqueeze(0)]
        if k > 1:
            forced, _ = self.gru(self.embed(taken[:, :-1]).transpose(0, 1), start.unsqueeze(0))
            states.append(forced)
        logits = self.head(torch.cat(states, 0))  # (k, S, A)
        term_logits = logits[terms.term_offset, terms.term_start]
        term_targets = taken[terms.term_start, terms.term_offset]
        loss = safe_mean(F.cross_entropy(term_logits, term_targets, reduction="none"))
        hits = (term_logits.argmax(-1) == term_targets).float()
        return loss, {"acc": float(hits.mean()) if hits.numel() else 0.0}


def factory(cfg: Any, *, belief_size: int, visual_size: int, num_actions: int, **_: Any) -> GID:
    check_config(cfg.get("name", "gid"), cfg)
    return GID(cfg, belief_size=belief_size, visual_size=visual_size, num_actions=num_actions)
