"""PBL: prediction of bootstrapped latents (Guo et al. 2020, as used by Ye et al. 2020/2021).

Forward: the same action-conditioned query as CPC|A (a GRU from h_t over a_t .. a_{t+j-1}); an MLP
of q_{t,j} predicts the L2-normalised φ_{t+j}, which is detached, so this half shapes the belief
only. Reverse: an MLP of φ_t predicts the detached belief h_t, so this half shapes the visual
encoder only: it must keep what the belief has made of the past. Each half is a squared error
averaged over features (the scale Ye's loss factors were tuned with).

Ye's code compares q_{t,j} with φ_{t+j-1} (its unrolled target window starts at t, not t+1), so
its first "prediction" is of the frame the belief has already seen; here q_{t,j} targets φ_{t+j}.

Logs: ``forward`` and ``reverse``.
"""

from __future__ import annotations

from typing import Any

import torch.nn.functional as F
from torch import Tensor

from vln.plugins.auxtasks.common import (
    ActionQuery,
    AuxTaskModule,
    Inputs,
    action_windows,
    check_config,
    mlp,
    prepare,
    select_terms,
)
from vln.plugins.auxtasks.windows import safe_mean, subsample, window_mask


class PBL(AuxTaskModule):
    def __init__(self, cfg: Any, *, belief_size: int, visual_size: int, num_actions: int) -> None:
        super().__init__(cfg, "pbl", belief_size=belief_size, visual_size=visual_size,
                         num_actions=num_actions, num_steps=int(cfg.num_steps))
        self.query = ActionQuery(num_actions, int(cfg.action_embed_size), belief_size)
        self.forward_head = mlp(belief_size, int(cfg.hidden_size), visual_size)
        self.reverse_head = mlp(visual_size, int(cfg.hidden_size), belief_size)

    def loss(self, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor, valid: Tensor,
             extras: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        x = prepare(self, beliefs, visual, actions, not_done, valid, extras)
        forward, reverse = self.forward_loss(x), self.reverse_loss(x)
        return forward + reverse, {"forward": float(forward.detach()), "reverse": float(reverse.detach())}

    def forward_loss(self, x: Inputs) -> Tensor:
        k = self.num_steps
        terms = select_terms(subsample(window_mask(x.not_done, x.valid, k), self.subsample_rate,
                                       x.generator))
        queries = self.query(x.beliefs[terms.start_t, terms.start_b],
                             action_windows(x.actions, terms.start_t, terms.start_b, k))
        prediction = F.normalize(self.forward_head(queries[terms.term_offset, terms.term_start]), dim=-1)
        target_t = terms.start_t[terms.term_start] + terms.term_offset + 1
        target = F.normalize(x.visual[target_t, terms.start_b[terms.term_start]].detach(), dim=-1)
        return safe_mean((prediction - target).pow(2).mean(-1))

    def reverse_loss(self, x: Inputs) -> Tensor:
        t, b = subsample(x.valid, self.subsample_rate, x.generator).nonzero(as_tuple=True)
        prediction = self.reverse_head(x.visual[t, b])
        return safe_mean((prediction - x.beliefs[t, b].detach()).pow(2).mean(-1))


def factory(cfg: Any, *, belief_size: int, visual_size: int, num_actions: int, **_: Any) -> PBL:
    check_config(cfg.get("name", "pbl"), cfg)
    return PBL(cfg, belief_size=belief_size, visual_size=visual_size, num_actions=num_actions)
