"""Non-learning reference agents: STOP, RANDOM and the oracle (the environment's expert).

They are ordinary policies (``nn.Module`` with ``step``/``sequence``) so evaluation, tables and
the sweep treat them like any trained agent. They work on any benchmark's action set: STOP is
found by name (the blocks world's STOP is action 80 of 81).

- ``stop``: STOP at the first step. SR 0 wherever the start is farther than the success radius.
- ``random``: a uniform draw (or ``probs``) every step, until it draws STOP or the env's horizon
  ends the episode. The draw is made inside the policy from its own seeded generator, as random
  logits whose argmax is the sample, so greedy evaluation is random too and still repeats.
- ``oracle``: the expert's action, read from obs key ``expert_action`` that the rollout supplies
  to policies declaring ``uses_expert``; STOP where the env gives none.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from vln.errors import UserError
from vln.interfaces import PolicyOutput, stop_action
from vln.rollout import EXPERT_KEY

NEG = -1e9  # logit of an action that must never be chosen (finite, so softmax has no NaN)


def stop_index(benchmark: Any) -> int:
    return stop_action(benchmark.action_names, f"benchmark {benchmark.name}'s STOP, RANDOM or oracle policy")


class _Baseline(nn.Module, ABC):
    """The Policy protocol with no learned state; subclasses give ``_logits`` (..., A)."""

    belief_size = 1
    visual_size = 1

    def __init__(self, num_actions: int, stop: int) -> None:
        super().__init__()
        self.num_actions, self.stop = int(num_actions), int(stop)

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        return torch.zeros(len(texts), 1, 1), torch.ones(len(texts), 1, dtype=torch.bool)

    def initial_state(self, batch_size: int) -> Tensor:
        return torch.zeros(batch_size, 0)

    @abstractmethod
    def _logits(self, obs: dict[str, Tensor], shape: tuple[int, ...]) -> Tensor:
        """Action logits of shape (*shape, A) for a batch of steps of the given leading shape."""

    def _output(self, obs: dict[str, Tensor], shape: tuple[int, ...], state: Any) -> PolicyOutput:
        empty = torch.zeros(*shape, 1)
        return PolicyOutput(self._logits(obs, shape), state, empty, empty, {})

    def step(self, obs: dict[str, Tensor], instruction: Any, state: Any, prev_action: Tensor,
             not_done: Tensor) -> PolicyOutput:
        return self._output(obs, tuple(not_done.shape), state)

    def sequence(self, obs: dict[str, Tensor], instruction: Any, prev_action: Tensor, not_done: Tensor,
                 valid: Tensor | None = None) -> PolicyOutput:
        return self._output(obs, tuple(not_done.shape), None)


class StopPolicy(_Baseline):
    def _logits(self, obs: dict[str, Tensor], shape: tuple[int, ...]) -> Tensor:
        logits = torch.full((*shape, self.num_actions), NEG)
        logits[..., self.stop] = 0.0
        return logits


class RandomPolicy(_Baseline):
    def __init__(self, num_actions: int, stop: int, probs: Sequence[float], seed: int) -> None:
        super().__init__(num_actions, stop)
        if probs:
            if len(probs) != num_actions or min(probs) < 0 or sum(probs) <= 0:
                raise UserError(f"policy.probs must be {num_actions} non-negative numbers (one per action), "
                                f"got {list(probs)}")
            p = torch.tensor(list(probs), dtype=torch.float64)
            self.log_probs = (p / p.sum()).log().float()
        else:
            self.log_probs = torch.zeros(num_actions)
        self.generator = torch.Generator().manual_seed(int(seed))

    def _logits(self, obs: dict[str, Tensor], shape: tuple[int, ...]) -> Tensor:
        # Gumbel-max: argmax(log p + Gumbel) is a draw from p; softmax-sampling it stays a draw from p.
        uniform = torch.rand((*shape, self.num_actions), generator=self.generator).clamp(1e-12, 1.0)
        return self.log_probs - torch.log(-torch.log(uniform))


class OraclePolicy(_Baseline):
    uses_expert = True

    def _logits(self, obs: dict[str, Tensor], shape: tuple[int, ...]) -> Tensor:
        if EXPERT_KEY not in obs:
            raise UserError("policy=oracle needs the rollout to pass the env's info['expert_action']")
        expert = obs[EXPERT_KEY].long().cpu()
        known = (expert >= 0) & (expert < self.num_actions)
        expert = torch.where(known, expert, torch.full_like(expert, self.stop))
        logits = torch.full((*shape, self.num_actions), NEG)
        logits.scatter_(-1, expert.reshape(*shape, 1), 0.0)
        return logits


def stop_factory(cfg: Any, *, benchmark: Any, **_: Any) -> StopPolicy:
    return StopPolicy(len(benchmark.action_names), stop_index(benchmark))


def random_factory(cfg: Any, *, benchmark: Any, **_: Any) -> RandomPolicy:
    return RandomPolicy(len(benchmark.action_names), stop_index(benchmark), list(cfg.probs), int(cfg.seed))


def oracle_factory(cfg: Any, *, benchmark: Any, **_: Any) -> OraclePolicy:
    return OraclePolicy(len(benchmark.action_names), stop_index(benchmark))
