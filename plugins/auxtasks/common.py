"""Pieces every auxiliary task shares: input checks, which belief a task learns on, term selection,
the action-conditioned query GRU of CPC|A and PBL.

``extras`` keys the tasks read (the trainer passes the policy's ``PolicyOutput.extras`` merged with
its own):
  ``aux_beliefs``       {task name: (T, B, H)} per-task beliefs of ``aux_fusion=attention``; a task
                        whose name is absent there learns on the policy's shared belief instead.
  ``generator``         a ``torch.Generator`` for subsampling and negative draws; without it the
                        global RNG is used, which ``vln.seeding.seed_everything`` seeds per run.
  ``progress_target``   (T, B) float, see ``vln.plugins.auxtasks.progress``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from vln.errors import UserError


def check_config(name: str, cfg: Any, *, windowed: bool = True) -> None:
    """Fail at build time, naming the task, rather than deep inside a training step."""
    if float(cfg.loss_factor) < 0:
        raise UserError(f"aux.{name}.loss_factor must be >= 0, got {cfg.loss_factor}")
    if not 0.0 < float(cfg.subsample_rate) <= 1.0:
        raise UserError(f"aux.{name}.subsample_rate must be in (0, 1], got {cfg.subsample_rate}")
    if windowed and int(cfg.num_steps) < 1:
        raise UserError(f"aux.{name}.num_steps must be >= 1, got {cfg.num_steps}")
    if int(cfg.hidden_size) < 1:
        raise UserError(f"aux.{name}.hidden_size must be >= 1, got {cfg.hidden_size}")


class AuxTaskModule(nn.Module):
    """The attributes ``vln.interfaces.AuxTask`` asks for, read once from the task's config.

    ``name`` is the option's name (``cfg.name``, added by the core), so a task finds its own belief
    in ``extras["aux_beliefs"]`` under the key the policy's fusion used.
    """

    def __init__(self, cfg: Any, default_name: str, *, belief_size: int, visual_size: int,
                 num_actions: int, num_steps: int) -> None:
        super().__init__()
        self.name = str(cfg.get("name", default_name))
        self.loss_factor = float(cfg.loss_factor)
        self.subsample_rate = float(cfg.subsample_rate)
        self.num_steps = int(num_steps)
        self.belief_size = int(belief_size)
        self.visual_size = int(visual_size)
        self.num_actions = int(num_actions)


class Inputs(NamedTuple):
    beliefs: Tensor  # (T, B, H), the task's own belief when fusion provides one
    visual: Tensor  # (T, B, D)
    actions: Tensor  # (T, B) long, padding replaced by the pad index ``num_actions``
    not_done: Tensor  # (T, B) bool
    valid: Tensor  # (T, B) bool
    generator: torch.Generator | None


def prepare(task: nn.Module, beliefs: Tensor, visual: Tensor, actions: Tensor, not_done: Tensor,
            valid: Tensor, extras: dict[str, Any]) -> Inputs:
    """Pick the task's belief, check shapes against the sizes the task was built for."""
    name: str = task.name
    per_task = extras.get("aux_beliefs")
    if per_task:
        if name not in per_task:
            raise KeyError(f"aux task '{name}': the policy's fusion has beliefs for {sorted(per_task)} "
                           "only; build it with the same task names as cfg.aux")
        beliefs = per_task[name]
    if beliefs.dim() != 3 or visual.dim() != 3 or beliefs.shape[:2] != visual.shape[:2]:
        raise ValueError(f"aux task '{name}': beliefs (T, B, H) and visual (T, B, D) expected, got "
                         f"{tuple(beliefs.shape)} and {tuple(visual.shape)}")
    steps_batch = beliefs.shape[:2]
    for label, tensor in (("actions", actions), ("not_done", not_done), ("valid", valid)):
        if tuple(tensor.shape) != tuple(steps_batch):
            raise ValueError(f"aux task '{name}': {label} must be (T, B) = {tuple(steps_batch)}, "
                             f"got {tuple(tensor.shape)}")
    if beliefs.shape[-1] != task.belief_size or visual.shape[-1] != task.visual_size:
        raise ValueError(f"aux task '{name}' was built for belief {task.belief_size} / visual "
                         f"{task.visual_size}, got {beliefs.shape[-1]} / {visual.shape[-1]}")
    valid = valid.bool()
    actions = actions.long()
    bad = valid & ((actions < 0) | (actions >= task.num_actions))
    if bool(bad.any()):
        t, b = (int(i) for i in bad.nonzero()[0])
        raise UserError(f"aux task '{name}': action {int(actions[t, b])} at step {t}, episode column "
                        f"{b} is outside 0..{task.num_actions - 1} (env and policy disagree on actions)")
    actions = torch.where(valid, actions, torch.full_like(actions, task.num_actions))
    return Inputs(beliefs, visual, actions, not_done.bool(), valid, extras.get("generator"))


class Terms(NamedTuple):
    """Selected (start, offset) terms, grouped by start so each start's unroll is computed once."""

    start_t: Tensor  # (S,) time of each start
    start_b: Tensor  # (S,) column of each start
    term_start: Tensor  # (N,) index into the starts
    term_offset: Tensor  # (N,) offset j - 1, in 0 .. k - 1


def select_terms(selected: Tensor) -> Terms:
    """From a (T, k, B) selection mask."""
    starts = selected.any(dim=1)
    start_t, start_b = starts.nonzero(as_tuple=True)
    term_start, term_offset = selected[start_t, :, start_b].nonzero(as_tuple=True)
    return Terms(start_t, start_b, term_start, term_offset)


def action_windows(actions: Tensor, start_t: Tensor, start_b: Tensor, length: int) -> Tensor:
    """(S, length): a_t .. a_{t+length-1} for each start; steps past the rollout are masked anyway."""
    steps = actions.shape[0]
    times = (start_t[:, None] + torch.arange(length, device=actions.device)).clamp(max=steps - 1)
    return actions[times, start_b[:, None]]


class ActionQuery(nn.Module):
    """A GRU started at the belief h_t and fed a_t .. a_{t+k-1}: output j-1 is the query q_{t,j}
    for step t+j, so the belief must carry what the actions will lead to."""

    def __init__(self, num_actions: int, embed_size: int, hidden_size: int) -> None:
        super().__init__()
        self.embed = nn.Embedding(num_actions + 1, embed_size)  # + the padding index
        self.gru = nn.GRU(embed_size, hidden_size)

    def forward(self, start: Tensor, actions: Tensor) -> Tensor:
        """start (S, H), actions (S, k) -> queries (k, S, H)."""
        out, _ = self.gru(self.embed(actions).transpose(0, 1), start.unsqueeze(0).contiguous())
        return out


def mlp(in_size: int, hidden_size: int, out_size: int) -> nn.Sequential:
    """The small probe every task uses: its capacity is kept low on purpose, so a low loss means the
    information is easy to read out of the belief rather than that the probe learned it."""
    return nn.Sequential(nn.Linear(in_size, hidden_size), nn.ReLU(), nn.Linear(hidden_size, out_size))
