"""progress: predict from the belief h_t how much of the path is left, remaining / initial geodesic
distance to the goal (the thesis's proposed future work; VLN-CE's progress monitor, which regresses
the fraction travelled from its second GRU, generalised into an auxiliary task of this family).

An MLP of h_t regresses the target with a squared error. The target is data, not something the
agent computes, so it reaches the task through ``extras``:

  ``extras["progress_target"]``: (T, B) float. Fill it with ``progress_target(distance, not_done)``
  where ``distance[t, b]`` is the env's per-step info ``geodesic_distance`` (metres to the goal)
  belonging to observation t of column b (index 0: the reset info), which ``vln.rollout`` keeps as
  ``Rollout.extras["geodesic_distance"]``. Non-finite targets (padding, an unreachable goal) and
  padding are masked out.

The task has no window (``num_steps`` = 0): one term per real step. Logs ``constant_mse``: the error
of the best constant prediction on the same terms (their variance), the level of a belief that
knows nothing about progress.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from vln.errors import UserError
from vln.plugins.auxtasks.common import AuxTaskModule, check_config, mlp, prepare
from vln.plugins.auxtasks.windows import safe_mean, subsample

TARGET_KEY = "progress_target"
INFO_KEY = "geodesic_distance"  # the env info the target comes from


class Progress(AuxTaskModule):
    def __init__(self, cfg: Any, *, belief_size: int, visual_size: int, num_actions: int) -> None:
        super().__init__(cfg, "progress", belief_size=belief_size, visual_size=visual_size,
                         num_actions=num_actions, num_steps=0)
        self.head = mlp(belief_size, int(cfg.hidden_size), 1)

    def loss(self, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor, valid: Tensor,
             extras: dict[str, Any]) -> tuple[Tensor, dict[str, float]]:
        x = prepare(self, beliefs, visual, actions, not_done, valid, extras)
        if TARGET_KEY not in extras:
            raise UserError(f"aux task '{self.name}' needs extras['{TARGET_KEY}'] (T, B): the trainer "
                            f"must fill it from the env's per-step info '{INFO_KEY}' "
                            "(vln.plugins.auxtasks.progress.progress_target)")
        target = extras[TARGET_KEY].to(x.beliefs)
        if target.shape != x.valid.shape:
            raise ValueError(f"aux task '{self.name}': {TARGET_KEY} must be (T, B) = "
                             f"{tuple(x.valid.shape)}, got {tuple(target.shape)}")
        t, b = subsample(x.valid & torch.isfinite(target), self.subsample_rate,
                         x.generator).nonzero(as_tuple=True)
        goal = target[t, b]
        loss = safe_mean((self.head(x.beliefs[t, b]).squeeze(-1) - goal).pow(2))
        constant_mse = safe_mean((goal - goal.mean()).pow(2))  # empty stays empty: 0
        return loss, {"constant_mse": float(constant_mse)}


def progress_target(distance: Tensor, not_done: Tensor) -> Tensor:
    """(T, B) remaining / initial distance, the initial one taken at each episode's first step, so a
    column holding several episodes back to back is normalised per episode. Where the initial
    distance is ~0 (started on the goal) the target is 0: nothing is left to travel."""
    steps = distance.shape[0]
    time = torch.arange(steps, device=distance.device)[:, None].expand_as(distance)
    episode_start = torch.where(~not_done.bool(), time, torch.zeros_like(time)).cummax(0).values
    initial = distance.gather(0, episode_start)
    ratio = distance / initial.clamp(min=1e-6)
    return torch.where(initial > 1e-6, ratio, torch.zeros_like(ratio))


def factory(cfg: Any, *, belief_size: int, visual_size: int, num_actions: int, **_: Any) -> Progress:
    check_config(cfg.get("name", "progress"), cfg, windowed=False)
    return Progress(cfg, belief_size=belief_size, visual_size=visual_size, num_actions=num_actions)
