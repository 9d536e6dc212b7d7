"""REINFORCE (Williams 1992) as Misra et al. (2017) run it: the total shaped return, no baseline.

The contextual bandit's loop (``bandit.py``: same supervised start with the direction head
re-drawn, entropy bonus λ = 0.1, Adam 2.5e-4, per-tensor clipping at 5, dev selection) with one
change: the action at step t is reinforced by the undiscounted return from t to the episode's end,
``G_t = Σ_{t' >= t} r_t'``, instead of its immediate reward. The paper finds this worse than the
bandit on the blocks (5.57 vs 3.60 mean distance error): the return mixes the credit of every
later action into each one.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor

from vln.plugins.trainers.bandit import BanditTrainer
from vln.rollout import Rollout, returns_to_go


class ReinforceTrainer(BanditTrainer):
    name = "reinforce"

    def target(self, batch: Rollout) -> Tensor:
        return returns_to_go(batch.rewards, batch.valid)


def factory(cfg: Any, **_: Any) -> ReinforceTrainer:
    return ReinforceTrainer(cfg)
