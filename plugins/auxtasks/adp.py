"""ADP: action distribution prediction (Ye et al. 2021's ``ActionDist``): how often will each action
be taken between step t and step t+k?

An MLP of [h_t, φ_{t+k}] predicts a distribution over actions, trained by KL(histogram of
a_t .. a_{t+k-1} ‖ prediction) on windows t .. t+k inside one episode.

The loss has a floor that no belief removes: many histograms are consistent with the same start
and end. The thesis saw ADP not decrease; to tell learning from noise the task logs, beside its
loss, ``marginal_kl``: the same KL, on the same windows, for the prediction that ignores its inputs
and always says the marginal action frequencies (the mean histogram over every usable window of
the batch: the best constant for those windows). ADP below ``marginal_kl`` uses the belief and the goal
frame; ADP at it has learned only action frequencies; above it, not even those yet. (The marginal
is taken over all usable windows, not only the subsampled ones, so that with few windows it is not
fitted to the very terms it is scored on.)

Logs: ``marginal_kl``.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from vln.plugins.auxtasks.common import (
    AuxTaskModule,
    action_windows,
    check_config,
    mlp,
    prepare,
)
from vln.plugins.auxtasks.windows import full_window_mask, safe_mean, subsample


class ADP(AuxTaskModule):
    def __init__(self, cfg: Any, *, belief_size: int, visual_size: int, num_actions: int) -> None:
        super().__init__(cfg, "adp", belief_size=belief_size, visual_size=visual_size,
                         num_actions=num_actions, num_steps=int(cfg.num_steps))
        self.head = mlp(belief_size + visual_size, int(cfg.hidden_size), num_actions)

    def loss(self, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor, valid: Tensor,
             extras: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        x = prepare(self, beliefs, visual, actions, not_done, valid, extras)
        k = self.num_steps
        usable = full_window_mask(x.not_done, x.valid, k)
        selected = subsample(usable, self.subsample_rate, x.generator)
        all_t, all_b = usable.nonzero(as_tuple=True)
        all_actions = action_windows(x.actions, all_t, all_b, k)
        all_histograms = F.one_hot(all_actions, self.num_actions).float().mean(1)
        kept = selected[all_t, all_b]
        t, b, histogram = all_t[kept], all_b[kept], all_histograms[kept]
        log_prediction = F.log_softmax(self.head(torch.cat([x.beliefs[t, b], x.visual[t + k, b]], -1)), -1)
        entropy_term = torch.xlogy(histogram, histogram).sum(-1)
        loss = safe_mean(entropy_term - (histogram * log_prediction).sum(-1))
        marginal = all_histograms.mean(0, keepdim=True)
        marginal_kl = safe_mean(entropy_term - torch.xlogy(histogram, marginal).sum(-1))
        return loss, {"marginal_kl": float(marginal_kl)}


def factory(cfg: Any, *, belief_size: int, visual_size: int, num_actions: int, **_: Any) -> ADP:
    check_config(cfg.get("name", "adp"), cfg)
    return ADP(cfg, belief_size=belief_size, visual_size=visual_size, num_actions=num_actions)
