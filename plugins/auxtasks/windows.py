"""Which (start, offset) terms of a rollout an auxiliary loss may use: the one place masks are made.

Every task looks at windows ``t .. t+j`` of a (T, B) rollout. A window is usable only if all of
its steps are real (``valid``) and belong to one episode: ``not_done`` is False where an episode
starts, so a window may not contain such a step after its first one. Rollouts are either padded
episodes (one per column, ``valid`` False after the end) or RL-style streams in which a column
holds several episodes back to back; the same rule covers both.

Ye et al.'s code builds these masks per boundary with ``mask[z - k : z] = False``; when a boundary
``z`` lies closer than ``k`` to the start of the rollout, ``z - k`` is negative, the slice is empty
and windows crossing that boundary stay unmasked. Here the test is a difference of cumulative
episode-break counts, which has no such edge.

Subsampling (``subsample``) keeps each usable term independently with probability
``subsample_rate``: the rate thins correlated neighbouring terms and bounds compute; it does not
rescale the loss (a mean over kept terms). ``safe_mean`` returns exactly 0 when nothing is kept,
still connected to the graph, so an all-masked batch adds nothing and never NaN (Ye's
``subsampled_mean`` is the ``.mean()`` of a possibly empty selection, which is NaN).
"""

from __future__ import annotations

import torch
from torch import Tensor


def window_mask(not_done: Tensor, valid: Tensor, num_steps: int) -> Tensor:
    """(T, num_steps, B) bool: ``[t, j - 1, b]`` is True iff steps t..t+j of column b are one episode.

    ``not_done`` and ``valid`` are (T, B), any dtype convertible to bool.
    """
    not_done = not_done.bool()
    valid = valid.bool()
    steps, batch = valid.shape
    if num_steps <= 0:
        return torch.zeros(steps, 0, batch, dtype=torch.bool, device=valid.device)
    # continues[t]: step t+1 is a real step of the same episode as step t.
    continues = valid[1:] & valid[:-1] & not_done[1:]
    breaks = torch.zeros(steps + num_steps, batch, dtype=torch.long, device=valid.device)
    breaks[1:steps] = torch.cumsum((~continues).long(), dim=0)
    # Past the rollout's end nothing continues: a count no window start can share.
    breaks[steps:] = breaks[steps - 1] + 1
    offsets = [breaks[j:j + steps] == breaks[:steps] for j in range(1, num_steps + 1)]
    return torch.stack(offsets, dim=1) & valid[:, None, :]


def full_window_mask(not_done: Tensor, valid: Tensor, num_steps: int) -> Tensor:
    """(T, B) bool: the whole window t..t+num_steps is one episode (GID, ADP)."""
    if num_steps <= 0:
        return valid.bool()
    return window_mask(not_done, valid, num_steps)[:, -1]


def subsample(mask: Tensor, rate: float, generator: torch.Generator | None = None) -> Tensor:
    """Keep each True entry with probability ``rate``; the global RNG when no generator is given."""
    if rate >= 1.0:
        return mask
    draws = torch.rand(mask.shape, generator=generator, device=mask.device)
    return mask & (draws < rate)


def safe_mean(values: Tensor) -> Tensor:
    """Mean of ``values``; exactly 0 (with the graph kept) when there are none."""
    return values.sum() / max(values.numel(), 1)
