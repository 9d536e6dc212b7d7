"""The STOP bias of decoding (``eval.stop_bias``): STOP's logit raised at every step of evaluation."""

from __future__ import annotations

import math

import pytest
import torch
from agents_tiny import ACTIONS, TinyNav, one_thread

from vln.errors import UserError
from vln.evaluation import evaluate, stop_bias
from vln.interfaces import PolicyOutput

single_thread = pytest.fixture(autouse=True)(one_thread)
STOP, FORWARD = ACTIONS.index("STOP"), ACTIONS.index("MOVE_FORWARD")


class _Hesitant(torch.nn.Module):
    """Walks forward, STOP's logit 0.45 below forward's at first and rising 0.1 a step."""

    def encode_instruction(self, texts):
        return torch.zeros(len(texts), 1, 1), torch.ones(len(texts), 1, dtype=torch.bool)

    def initial_state(self, batch_size):
        return torch.zeros(batch_size, 1)

    def step(self, obs, instruction, state, prev_action, not_done):
        steps = torch.where(not_done[:, None], state + 1.0, torch.zeros_like(state))
        n = len(prev_action)
        logits = torch.full((n, len(ACTIONS)), -5.0)
        logits[:, FORWARD] = 1.0
        logits[:, STOP] = 0.55 + 0.1 * steps[:, 0]
        return PolicyOutput(logits, steps, torch.zeros(n, 1), torch.zeros(n, 1), {})


def test_the_bias_stops_the_agent_sooner_and_zero_changes_nothing():
    benchmark = TinyNav(val=4, max_steps=30)
    policy = _Hesitant()
    _, plain = evaluate(policy, benchmark, "val", num_envs=2, async_envs=False)
    _, biased = evaluate(policy, benchmark, "val", num_envs=2, async_envs=False,
                         logit_bias=stop_bias(0.3, ACTIONS))
    # STOP overtakes forward at step 5 (0.55 + 0.5 > 1), with the bias at step 2 (0.55 + 0.2 + 0.3)
    assert [r["steps"] for r in plain] == [6] * 4
    assert [r["steps"] for r in biased] == [3] * 4
    assert stop_bias(0.0, ACTIONS) is None  # evaluated as without a bias
    assert stop_bias(-1.5, ACTIONS).tolist() == [-1.5, 0.0, 0.0, 0.0]


def test_a_bias_that_cannot_apply_says_why():
    with pytest.raises(UserError, match="eval.stop_bias must be a finite number, got nan"):
        stop_bias(math.nan, ACTIONS)
    with pytest.raises(UserError, match=r"needs a STOP action; the benchmark has \['LEFT', 'RIGHT'\]"):
        stop_bias(1.0, ("LEFT", "RIGHT"))
