"""Seq2Seq (VLN-CE, Krantz et al. 2020): instruction state and pooled RGB-D features into one GRU.

The instruction is summarised once per episode by an LSTM over the instruction encoder's token
features (its last valid hidden state, VLN-CE's ``final_state_only``); every step concatenates it
with the linear embedding of each modality's pooled visual feature (and optionally the previous
action) and feeds a GRU whose state is the belief the action head and the aux tasks read.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from vln.interfaces import PolicyOutput
from vln.plugins.policies.recurrent import RecurrentPolicy


class Seq2SeqPolicy(RecurrentPolicy):
    num_rnn_states = 1

    def __init__(self, cfg: Any, *, num_actions: int, instruction_encoder: nn.Module,
                 visual_encoder: nn.Module, aux_cfg: Any) -> None:
        super().__init__(num_actions=num_actions, instruction_encoder=instruction_encoder,
                         visual_encoder=visual_encoder, ablate_instruction=cfg.ablate_instruction,
                         visual_dropout=cfg.visual_dropout)
        self.hidden_size = int(cfg.hidden_size)
        self.instruction_rnn = nn.LSTM(instruction_encoder.output_size, int(cfg.instruction_hidden_size),
                                       batch_first=True)
        self.visual_linear = nn.ModuleDict({
            m: nn.Sequential(nn.Linear(visual_encoder.output_sizes[m], int(cfg.visual_size)), nn.ReLU())
            for m in self.modalities})
        self.visual_size = int(cfg.visual_size) * len(self.modalities)
        self.prev_action_embedding = (nn.Embedding(num_actions + 1, int(cfg.prev_action_size))
                                      if cfg.use_prev_action else None)
        input_size = int(cfg.instruction_hidden_size) + self.visual_size
        input_size += int(cfg.prev_action_size) if cfg.use_prev_action else 0
        self._build_fusion(aux_cfg, input_size=input_size, hidden_size=self.hidden_size,
                           key_size=self.visual_size)
        self.gru = nn.GRU(input_size, self.hidden_size) if self.fusion is None else None
        self.belief_size = self.hidden_size
        self.action_head = nn.Linear(self.hidden_size, num_actions)
        self.progress_monitor = nn.Linear(self.hidden_size, 1) if cfg.progress_monitor else None
        self.progress_monitor_alpha = float(cfg.progress_monitor_alpha)

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        """(B, 1, H) final LSTM state, so acting does not rerun the LSTM every step."""
        features, mask = self._instruction_features(texts)
        lengths = mask.sum(1).clamp(min=1).cpu()
        packed = nn.utils.rnn.pack_padded_sequence(features, lengths, batch_first=True, enforce_sorted=False)
        _, (h, _) = self.instruction_rnn(packed)
        state = h[-1]
        if self.ablate_instruction:
            state = torch.zeros_like(state)
        return state.unsqueeze(1), torch.ones(state.shape[0], 1, dtype=torch.bool, device=state.device)

    def _forward(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: dict[str, Tensor],
                 prev_action: Tensor, not_done: Tensor, valid: Tensor | None) -> PolicyOutput:
        steps = not_done.shape[0]
        visual = self._encode_visual(obs, valid)
        embedded = torch.cat([self.visual_linear[m](visual[m][1]) for m in self.modalities], -1)
        parts = [instruction[0][:, 0].unsqueeze(0).expand(steps, -1, -1), embedded]
        if self.prev_action_embedding is not None:
            parts.append(self.prev_action_embedding((prev_action + 1) * not_done.long()))
        extras: dict[str, Any] = {}
        new_state: dict[str, Any] = {"rnn": []}
        belief = self._belief(self.gru, torch.cat(parts, -1), embedded, state, not_done, valid, new_state,
                              extras)
        if self.progress_monitor is not None:
            extras["progress"] = torch.tanh(self.progress_monitor(belief)).squeeze(-1)
        return PolicyOutput(self.action_head(belief), self._stack_state(new_state), belief, embedded, extras)


def factory(cfg: Any, *, benchmark: Any, instruction_encoder: nn.Module, visual_encoder: nn.Module,
            aux_cfg: Any = None, **_: Any) -> Seq2SeqPolicy:
    return Seq2SeqPolicy(cfg, num_actions=len(benchmark.action_names),
                         instruction_encoder=instruction_encoder, visual_encoder=visual_encoder,
                         aux_cfg=aux_cfg)
