"""The auxiliary part of every trainer's loss, in one place so imitation, DAgger and the RL
trainers add it the same way and log it under the same keys.

    aux_total, logs = aux_objective(ctx.aux_tasks, out, actions=..., not_done=..., valid=...,
                                    extras={"progress_target": ...},
                                    fusion_entropy_coef=fusion_entropy_coef(ctx.cfg))
    loss = task_loss + aux_total

``aux_total`` = Σ_i β_i · L_i − c · H(fusion weights); with ``aux=[]`` and no fusion it is an exact
0, so the loss is bit-for-bit the baseline's. ``out`` is the policy's ``PolicyOutput`` from
``sequence`` (beliefs (T, B, H) and visual (T, B, D)); ``actions`` are the actions taken at each
step (the ones that produced the next observation).

Metric keys (the convention ``vln plot`` and the loggers read; trainers add ``loss/task`` and
``loss/total`` themselves):
  ``aux/<task>``          the task's unweighted loss
  ``aux/<task>/<sub>``    what the task logs beside it (cpca pos/neg/acc, pbl forward/reverse,
                          gid acc, adp marginal_kl, progress constant_mse)
  ``loss/aux``            ``aux_total``
  ``fusion/entropy``      mean entropy of the fusion weights
  ``fusion/weight/<task>`` mean weight of each task's belief
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from vln.interfaces import AuxTask, PolicyOutput
from vln.plugins.auxtasks import fusion_entropy_coef

__all__ = ["aux_objective", "fusion_entropy_coef"]


def aux_objective(aux_tasks: Mapping[str, AuxTask], output: PolicyOutput, *, actions: Tensor,
                  not_done: Tensor, valid: Tensor, extras: Mapping[str, Any] | None = None,
                  fusion_entropy_coef: float = 0.0) -> tuple[Tensor, dict[str, float]]:
    merged = {**(output.extras or {}), **(extras or {})}
    total = torch.zeros((), device=output.belief.device, dtype=output.belief.dtype)
    logs: dict[str, float] = {}
    for name, task in aux_tasks.items():
        loss, task_logs = task.loss(output.belief, output.visual, actions, not_done, valid, merged)
        total = total + task.loss_factor * loss
        logs[f"aux/{name}"] = float(loss.detach())
        logs.update({f"aux/{name}/{key}": float(value) for key, value in task_logs.items()})
    entropy = merged.get("fusion_entropy")
    if entropy is not None:
        if fusion_entropy_coef:
            total = total - fusion_entropy_coef * entropy
        logs["fusion/entropy"] = float(entropy.detach())
        weights = merged["fusion_weights"].detach()
        real = valid.bool()
        names = list(merged["aux_beliefs"])
        means = weights[real].mean(0) if bool(real.any()) else weights.reshape(-1, len(names)).mean(0)
        logs.update({f"fusion/weight/{n}": float(w) for n, w in zip(names, means, strict=True)})
    if aux_tasks or entropy is not None:
        logs["loss/aux"] = float(total.detach())
    return total, logs
