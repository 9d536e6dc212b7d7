"""Batching variable-length token features: zero padding plus a True-means-token mask."""

from __future__ import annotations

from collections.abc import Sequence

import torch


def pad_sequences(
    rows: Sequence[torch.Tensor], *, device: torch.device | str | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """(L_i, D) tensors -> features (B, max L, D), mask (B, max L).

    A sequence with no rows becomes one zero row marked as a token: attention over a fully masked
    sequence is undefined (softmax of all -inf), and an empty instruction should read as "no
    information", not crash the policy.
    """
    rows = [r if r.shape[0] > 0 else r.new_zeros(1, r.shape[1]) for r in rows]
    lengths = torch.tensor([r.shape[0] for r in rows])
    features = torch.nn.utils.rnn.pad_sequence(list(rows), batch_first=True)
    mask = torch.arange(features.shape[1])[None, :] < lengths[:, None]
    if device is not None:
        features, mask = features.to(device), mask.to(device)
    return features, mask
