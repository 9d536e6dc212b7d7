"""The shared window masks against a brute-force definition, on random rollouts."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from vln.plugins.auxtasks.windows import full_window_mask, safe_mean, subsample, window_mask


def brute_force(not_done: torch.Tensor, valid: torch.Tensor, k: int) -> torch.Tensor:
    steps, batch = valid.shape
    out = torch.zeros(steps, k, batch, dtype=torch.bool)
    for b in range(batch):
        for t in range(steps):
            for j in range(1, k + 1):
                end = t + j
                out[t, j - 1, b] = (end < steps and bool(valid[t:end + 1, b].all())
                                    and bool(not_done[t + 1:end + 1, b].all()))
    return out


@st.composite
def rollouts(draw):
    steps = draw(st.integers(1, 12))
    batch = draw(st.integers(1, 3))
    flags = st.lists(st.booleans(), min_size=steps * batch, max_size=steps * batch)
    not_done = torch.tensor(draw(flags)).reshape(steps, batch)
    # valid: a real prefix per column (padded episodes) or arbitrary holes (defensive)
    valid = torch.tensor(draw(flags)).reshape(steps, batch)
    return not_done, valid, draw(st.integers(1, 5))


@settings(max_examples=100, deadline=None)
@given(rollouts())
def test_window_mask_matches_the_definition(case):
    not_done, valid, k = case
    assert torch.equal(window_mask(not_done, valid, k), brute_force(not_done, valid, k))
    assert torch.equal(full_window_mask(not_done, valid, k), brute_force(not_done, valid, k)[:, -1])


def test_boundary_closer_than_k_to_the_rollout_start_is_still_masked():
    # Ye et al.'s `mask[z - k : z] = False` is an empty slice for z < k: the windows starting at
    # 0 that cross the boundary at z = 1 stayed valid there.
    not_done = torch.tensor([[False], [False], [True], [True], [True], [True], [True]])
    valid = torch.ones(7, 1, dtype=torch.bool)
    mask = window_mask(not_done, valid, 4)
    assert not mask[0].any()  # step 0 is a one-step episode
    assert mask[1, :, 0].tolist() == [True, True, True, True]
    assert full_window_mask(not_done, valid, 4)[:, 0].tolist() == [False, True, True, False,
                                                                    False, False, False]


def test_windows_stop_at_padding_and_at_the_rollout_end():
    not_done = torch.ones(5, 1, dtype=torch.bool)
    not_done[0] = False
    valid = torch.tensor([[True], [True], [True], [False], [False]])
    assert window_mask(not_done, valid, 2)[:, :, 0].tolist() == [[True, True], [True, False],
                                                                  [False, False], [False, False],
                                                                  [False, False]]


def test_subsample_keeps_the_given_fraction_and_only_real_terms():
    mask = torch.zeros(200, 4, 50, dtype=torch.bool)
    mask[:100] = True
    kept = subsample(mask, 0.2, torch.Generator().manual_seed(0))
    assert not kept[100:].any()
    assert kept[:100].float().mean().item() == pytest.approx(0.2, abs=0.01)
    again = subsample(mask, 0.2, torch.Generator().manual_seed(0))
    assert torch.equal(kept, again)
    assert subsample(mask, 1.0) is mask


def test_subsample_uses_the_global_rng_when_no_generator_is_given():
    mask = torch.ones(50, 50, dtype=torch.bool)
    torch.manual_seed(7)
    first = subsample(mask, 0.5)
    torch.manual_seed(7)
    assert torch.equal(first, subsample(mask, 0.5))


def test_safe_mean_of_nothing_is_an_exact_zero_that_keeps_the_graph():
    weight = torch.ones(3, requires_grad=True)
    empty = (weight[:0] * 2.0)
    mean = safe_mean(empty)
    assert mean.item() == 0.0 and mean.grad_fn is not None
    mean.backward()
    assert torch.equal(weight.grad, torch.zeros(3))
