"""Cross-Modal Attention policy (VLN-CE, Krantz et al. 2020), on any instruction/visual encoder.

Per step, as VLN-CE's CMANet:
  1. a first GRU reads each modality's pooled visual embedding and the previous action: h¹_t;
  2. h¹_t queries the instruction tokens (the policy's BiLSTM over the encoder's token features,
     run once per episode) -> attended text ã_t;
  3. ã_t queries each modality's spatial cells (keys and values projected from the encoder's
     spatial features) -> attended visual features;
  4. [h¹_t, ã_t, attended visual, previous action] -> linear + ReLU -> a second GRU: h²_t, the
     belief the action head, the optional progress monitor and the aux tasks read.
With ``room_head`` (not VLN-CE's; ``room_head.RoomHead``) the per-cell chance that the frame shows
the goal's room type joins the inputs of the first GRU and of step 4; with ``next_room`` too, the
first GRU also reads the frame's share of each room type (which rooms it has walked through), h¹_t
queries the instruction a second time for the next room on the way, and step 4 reads the per-cell
chance that the frame shows that room's type. With ``first_turn``, the words' answer to which way
the route leaves the start (four chances, the same at every step) joins the inputs of the first
GRU and of step 4. With ``goal_object``, the per-cell chance that the frame shows the goal's
object joins the inputs of the first GRU and of step 4 as ``p_goal`` does. With ``bump_sensor``
(not VLN-CE's either) the previous action of steps 1 and 4 is "MOVE_FORWARD, blocked" where the
environment's ``blocked`` says so. With aux tasks under ``aux_fusion=attention`` the per-task
belief GRUs take the second GRU's place and their fused state is h²_t. Only the data flow is
VLN-CE's; sizes are the config's.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from vln.errors import UserError
from vln.interfaces import PolicyOutput
from vln.plugins.policies.recurrent import RecurrentPolicy, attend, run_gru
from vln.plugins.policies.room_head import RoomHead


class CMAPolicy(RecurrentPolicy):
    num_rnn_states = 2

    def __init__(self, cfg: Any, *, num_actions: int, instruction_encoder: nn.Module,
                 visual_encoder: nn.Module, aux_cfg: Any, room_types: Sequence[str] = (),
                 room_grid: int = 0) -> None:
        super().__init__(num_actions=num_actions, instruction_encoder=instruction_encoder,
                         visual_encoder=visual_encoder, ablate_instruction=cfg.ablate_instruction,
                         visual_dropout=cfg.visual_dropout)
        hidden = self.hidden_size = int(cfg.hidden_size)
        half = hidden // 2
        vsize = int(cfg.visual_size)
        self.instruction_rnn = nn.LSTM(instruction_encoder.output_size, int(cfg.instruction_hidden_size),
                                       batch_first=True, bidirectional=True)
        text_size = 2 * int(cfg.instruction_hidden_size)
        self.visual_linear = nn.ModuleDict({
            m: nn.Sequential(nn.Linear(visual_encoder.output_sizes[m], vsize), nn.ReLU())
            for m in self.modalities})
        self.visual_kv = nn.ModuleDict({m: nn.Linear(visual_encoder.output_sizes[m], half + vsize)
                                        for m in self.modalities})
        self.visual_size = vsize * len(self.modalities)
        self.room_head = None
        labelled = bool(room_types) and "rgb" in self.modalities
        wanted = labelled if cfg.room_head is None else bool(cfg.room_head)
        if wanted:
            if not labelled:
                raise UserError("policy.room_head=true needs RGB and room labels on the training split "
                                "(env=rooms, env.room_labels > 0); set policy.room_head=false otherwise")
            next_room = True if cfg.next_room is None else bool(cfg.next_room)
            first_turn = True if cfg.first_turn is None else bool(cfg.first_turn)
            self.room_head = RoomHead(text_size, len(room_types), room_grid, next_room=next_room,
                                      first_turn=first_turn, goal_object=bool(cfg.goal_object))
            self.raw_obs = ("rgb",)
        else:
            for name in ("next_room", "first_turn", "goal_object"):
                if getattr(cfg, name):
                    raise UserError(f"policy.{name}=true needs the room head (policy.room_head)")
        goal_cells = self.room_head.num_cells if self.room_head is not None else 0
        object_cells = goal_cells if getattr(self.room_head, "object_query", None) is not None else 0
        self.next_room = self.room_head is not None and self.room_head.next_type is not None
        shares = len(room_types) + 1 if self.next_room else 0
        turns = self.room_head.num_turns if self.room_head is not None else 0
        self.bump_sensor = bool(cfg.bump_sensor)
        # 0 at an episode's start, a + 1 after action a, num_actions + 1 after a blocked step
        self.prev_action_embedding = nn.Embedding(num_actions + 1 + self.bump_sensor,
                                                  int(cfg.prev_action_size))
        gru_in = self.visual_size + int(cfg.prev_action_size) + goal_cells + object_cells + shares + turns
        self.gru = nn.GRU(gru_in, hidden)
        self.state_q = nn.Linear(hidden, half)
        self.text_k = nn.Linear(text_size, half)
        self.text_q = nn.Linear(text_size, half)
        self.scale = half ** -0.5
        if self.next_room:  # the words of the next room are not those step 2 attends to
            self.next_q = nn.Linear(hidden, half)
            self.next_k = nn.Linear(text_size, half)
        self._half = half
        compress_in = (hidden + text_size + self.visual_size + int(cfg.prev_action_size)
                       + goal_cells * (1 + self.next_room) + object_cells + turns)
        self.compress = nn.Sequential(nn.Linear(compress_in, hidden), nn.ReLU())
        self._build_fusion(aux_cfg, input_size=hidden, hidden_size=hidden, key_size=self.visual_size)
        self.second_gru = nn.GRU(hidden, hidden) if self.fusion is None else None
        self.belief_size = hidden
        self.action_head = nn.Linear(hidden, num_actions)
        self.progress_monitor = nn.Linear(hidden, 1) if cfg.progress_monitor else None
        self.progress_monitor_alpha = float(cfg.progress_monitor_alpha)

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        """(B, L, 2·H_i) BiLSTM token states (zero on padding) and the token mask."""
        features, mask = self._instruction_features(texts)
        lengths = mask.sum(1).clamp(min=1).cpu()
        packed = nn.utils.rnn.pack_padded_sequence(features, lengths, batch_first=True, enforce_sorted=False)
        out, _ = self.instruction_rnn(packed)
        out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=features.shape[1])
        if self.ablate_instruction:
            out = torch.zeros_like(out)
        return out, mask

    def _forward(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: dict[str, Tensor],
                 prev_action: Tensor, not_done: Tensor, valid: Tensor | None) -> PolicyOutput:
        text, text_mask = instruction
        visual = self._encode_visual(obs, valid)
        embedded = torch.cat([self.visual_linear[m](visual[m][1]) for m in self.modalities], -1)
        prev = self.prev_action_embedding(self._previous(obs, prev_action, not_done))
        new_state: dict[str, Any] = {"rnn": []}
        extras: dict[str, Any] = {}
        cells, shares, turn = [], [], []
        if self.room_head is not None:
            extras.update(self.room_head(obs["rgb"], text, text_mask, valid))
            cells = [extras["p_goal"], *([extras["p_object"]] if "p_object" in extras else [])]
            if self.next_room:
                shares = [extras["room_types"].softmax(-1).mean(-2)]
            if "first_turn" in extras:
                turn = [extras["first_turn"].softmax(-1).expand(embedded.shape[0], -1, -1)]
        h1, last = run_gru(self.gru, torch.cat([embedded, prev, *cells, *shares, *turn], -1),
                           state["rnn"][:, 0], not_done)
        new_state["rnn"].append(last)

        attended_text = attend(self.state_q(h1), self.text_k(text), text, text_mask, self.scale)
        query = self.text_q(attended_text)
        attended_visual = []
        for m in self.modalities:
            keys, values = self.visual_kv[m](visual[m][0]).split([self._half, self.visual_kv[m].out_features
                                                                  - self._half], -1)
            attended_visual.append(attend(query, keys, values, None, self.scale))
        if self.next_room:
            words = attend(self.next_q(h1), self.next_k(text), text, text_mask, self.scale)
            extras.update(self.room_head.next(words, extras["room_types"]))
            cells = [*cells, extras["p_next"]]
        x = self.compress(torch.cat([h1, attended_text, *attended_visual, prev, *cells, *turn], -1))

        belief = self._belief(self.second_gru, x, embedded, state, not_done, valid, new_state, extras)
        if self.progress_monitor is not None:
            extras["progress"] = torch.tanh(self.progress_monitor(belief)).squeeze(-1)
        return PolicyOutput(self.action_head(belief), self._stack_state(new_state), belief, embedded, extras)

    def _previous(self, obs: dict[str, Tensor], prev_action: Tensor, not_done: Tensor) -> Tensor:
        token = (prev_action + 1) * not_done.long()
        if not self.bump_sensor:
            return token
        if "blocked" not in obs:
            raise UserError("policy.bump_sensor=true needs the environment's 'blocked' observation "
                            "(env=rooms, env=vlnce); set policy.bump_sensor=false")
        return torch.where(obs["blocked"].bool() & not_done, self.num_actions + 1, token)

    def supervised_losses(self, extras: dict[str, Tensor], obs: dict[str, Tensor], valid: Tensor
                          ) -> dict[str, Tensor]:
        if self.room_head is None or "room_types" not in obs:
            return {}
        words: dict[str, Tensor] = {}
        if self.next_room:
            words.update(next_logits=extras["next_type"][valid], next_type=obs["next_type"][valid])
        if "first_turn" in extras:
            words.update(turn_logits=extras["first_turn"], first_turn=obs["first_turn"][0])
        if "object" in extras:
            words.update(object_logits=extras["object"][valid], goal_object=obs["goal_object"][valid])
        return self.room_head.losses(extras["room_types"][valid], extras["goal_type"],
                                     obs["room_types"][valid], obs["goal_type"][0], **words)


def factory(cfg: Any, *, benchmark: Any, instruction_encoder: nn.Module, visual_encoder: nn.Module,
            aux_cfg: Any = None, **_: Any) -> CMAPolicy:
    return CMAPolicy(cfg, num_actions=len(benchmark.action_names), instruction_encoder=instruction_encoder,
                     visual_encoder=visual_encoder, aux_cfg=aux_cfg,
                     room_types=getattr(benchmark, "room_types", ()),
                     room_grid=getattr(benchmark, "room_label_grid", 0))
