"""Per-task belief modules fused by attention for the policy (Ye et al. 2021), or none (shared).

With ``aux_fusion=attention`` each auxiliary task gets its own GRU over the policy's per-step input
embedding, so tasks that pull the representation different ways do not fight over one state; the
policy acts on an attention-weighted mix of them. Weights are softmax_i(h^i · key(obs) / √H), the
key a linear map of an observation embedding, and the trainer adds an entropy bonus
(−c · H(weights), ``aux_fusion_entropy_coef``) so the policy does not lock onto one module early.
With ``aux_fusion=shared`` (or no aux task) there is nothing to build: every task learns on the
policy's own belief.

How a policy uses it (``aux_cfg`` is what ``vln.experiment`` passes to the policy factory,
``{"tasks": cfg.aux, "fusion": cfg.aux_fusion}``)::

    self.fusion = build_fusion(aux_cfg, input_size=I, hidden_size=H, key_size=K)  # or None
    # acting, x (B, I), key_obs (B, K), state (n, B, H) from fusion.initial_state(B):
    out = self.fusion.step(x, key_obs, state, not_done)
    # training over padded episodes, x (T, B, I), key_obs (T, B, K):
    out = self.fusion.sequence(x, key_obs, not_done, valid=valid)
    belief = out.fused                        # what the rest of the policy reads instead of its GRU's
    extras.update(self.fusion.extras(out))    # aux_beliefs / fusion_weights / fusion_entropy

``FusionOutput``: ``fused`` (…, B, H); ``per_task`` (n, …, B, H) in ``task_names`` order;
``weights`` (…, B, n), summing to 1; ``entropy`` scalar mean entropy of the weights over real
steps; ``state`` (n, B, H) to carry to the next call.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import torch
from torch import Tensor, nn

from vln.errors import UserError

MODES = ("attention", "shared")


class FusionOutput(NamedTuple):
    fused: Tensor
    per_task: Tensor
    weights: Tensor
    entropy: Tensor
    state: Tensor


class BeliefFusion(nn.Module):
    def __init__(self, input_size: int, hidden_size: int, task_names: Sequence[str],
                 key_size: int | None = None) -> None:
        super().__init__()
        if not task_names:
            raise ValueError("BeliefFusion needs at least one task")
        self.task_names = tuple(task_names)
        self.input_size = int(input_size)
        self.hidden_size = int(hidden_size)
        self.beliefs = nn.ModuleList(nn.GRU(self.input_size, self.hidden_size) for _ in self.task_names)
        self.key = nn.Linear(int(key_size if key_size is not None else input_size), self.hidden_size)
        self.scale = math.sqrt(self.hidden_size)

    def initial_state(self, batch_size: int, device: torch.device | str | None = None) -> Tensor:
        return torch.zeros(len(self.task_names), batch_size, self.hidden_size, device=device)

    def step(self, x: Tensor, key_obs: Tensor, state: Tensor, not_done: Tensor) -> FusionOutput:
        """One step: x (B, I), key_obs (B, K), state (n, B, H), not_done (B,)."""
        out = self.sequence(x.unsqueeze(0), key_obs.unsqueeze(0), not_done.reshape(1, -1), state=state)
        return FusionOutput(out.fused[0], out.per_task[:, 0], out.weights[0], out.entropy, out.state)

    def sequence(self, x: Tensor, key_obs: Tensor, not_done: Tensor, state: Tensor | None = None,
                 valid: Tensor | None = None) -> FusionOutput:
        """x (T, B, I), key_obs (T, B, K), not_done (T, B); state resets where not_done is False.

        ``valid`` (T, B) restricts the entropy average to real steps.
        """
        steps, batch = x.shape[:2]
        keep = not_done.reshape(steps, batch).to(x.dtype)
        if state is None:
            state = self.initial_state(batch, x.device)
        # Run each GRU over stretches with no reset inside, zeroing the state of columns that reset.
        resets = ((keep[1:] == 0).any(1).nonzero(as_tuple=True)[0] + 1).tolist()
        cuts = [0, *resets, steps]
        per_task, finals = [], []
        for i, gru in enumerate(self.beliefs):
            hidden = state[i:i + 1]
            pieces = []
            for start, end in zip(cuts[:-1], cuts[1:], strict=True):
                out, hidden = gru(x[start:end], hidden * keep[start][None, :, None])
                pieces.append(out)
            per_task.append(torch.cat(pieces, 0))
            finals.append(hidden[0])
        beliefs = torch.stack(per_task, 0)  # (n, T, B, H)
        scores = torch.einsum("ntbh,tbh->tbn", beliefs, self.key(key_obs)) / self.scale
        weights = scores.softmax(-1)
        fused = torch.einsum("tbn,ntbh->tbh", weights, beliefs)
        entropy = -(weights * scores.log_softmax(-1)).sum(-1)
        mask = torch.ones_like(entropy) if valid is None else valid.to(entropy.dtype)
        mean_entropy = (entropy * mask).sum() / mask.sum().clamp(min=1)
        return FusionOutput(fused, beliefs, weights, mean_entropy, torch.stack(finals, 0))

    def extras(self, out: FusionOutput) -> dict[str, Any]:
        """The ``PolicyOutput.extras`` entries the aux tasks and ``aux_objective`` read."""
        return {"aux_beliefs": dict(zip(self.task_names, out.per_task, strict=True)),
                "fusion_weights": out.weights, "fusion_entropy": out.entropy}


def fusion_mode(aux_cfg: Any) -> str:
    mode = str(aux_cfg.get("fusion", "attention"))
    if mode not in MODES:
        raise UserError(f"aux_fusion must be one of {', '.join(MODES)}, got '{mode}'")
    return mode


def task_names(aux_cfg: Any) -> list[str]:
    """The selected aux options, in the order the fusion's modules are built."""
    return list((aux_cfg.get("tasks") or {}).keys())


def build_fusion(aux_cfg: Any, *, input_size: int, hidden_size: int,
                 key_size: int | None = None) -> BeliefFusion | None:
    """A ``BeliefFusion`` over the selected tasks, or None for ``shared`` fusion or ``aux=[]``, in
    which case the policy keeps its own belief and the tasks use it."""
    names = task_names(aux_cfg)
    if fusion_mode(aux_cfg) == "shared" or not names:
        return None
    return BeliefFusion(input_size, hidden_size, names, key_size)
