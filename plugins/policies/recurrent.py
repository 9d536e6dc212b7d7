"""What Seq2Seq and CMA share: one forward pass over (T, B) that serves acting and training alike.

``step`` is ``sequence`` with T = 1 and an explicit state, so acting step by step and training on
whole episodes compute the same function (a test checks that the logits agree). Recurrent state
resets where ``not_done`` is False, as in habitat's RNN state encoder: the GRU runs over stretches
with no reset inside, so a training batch whose episodes all start at t = 0 is one GRU call.

Visual features: the visual encoder runs on the (T·B) flattened frames. Where it is frozen, the
trainer stores what it computes instead of the images (``cache_visual``, VLN-CE's LMDB of ResNet
features), under obs keys ``visual_feats/...``, and the forward pass reads them back:
  - an encoder with no trainable weight is cached whole: ``visual_feats/<modality>/spatial`` and
    ``.../pooled``;
  - an encoder whose backbones are frozen under trainable heads may say so with
    ``frozen_backbone = True`` and the pair ``frozen_features(obs) -> {name: (B, ...) tensor}`` /
    ``from_frozen_features(features) -> {modality: (spatial, pooled)}``: only the backbone outputs
    are stored (``visual_feats/<name>``) and the heads keep training.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor, nn

from vln.errors import UserError
from vln.interfaces import PolicyOutput
from vln.plugins.auxtasks.fusion import build_fusion

FEATURE_PREFIX = "visual_feats/"


def run_gru(gru: nn.GRU, x: Tensor, hidden: Tensor, not_done: Tensor) -> tuple[Tensor, Tensor]:
    """x (T, B, I), hidden (B, H), not_done (T, B) -> outputs (T, B, H), last hidden (B, H)."""
    steps = x.shape[0]
    keep = not_done.to(x.dtype)
    cuts = [0, *(((keep[1:] == 0).any(1)).nonzero(as_tuple=True)[0] + 1).tolist(), steps]
    h = hidden.unsqueeze(0)
    pieces = []
    for start, end in zip(cuts[:-1], cuts[1:], strict=True):
        out, h = gru(x[start:end], h * keep[start][None, :, None])
        pieces.append(out)
    return torch.cat(pieces, 0), h[0]


def attend(query: Tensor, keys: Tensor, values: Tensor, mask: Tensor | None, scale: float) -> Tensor:
    """Scaled dot-product attention of (T, B, H) queries over per-(T, B) or per-B key sets.

    keys/values are (B, L, ·) (the instruction, shared over time) or (T, B, N, ·) (spatial
    features, one set per step). Masked positions get -1e9, not -inf, so an all-padding row gives
    a uniform average of zero vectors rather than NaN.
    """
    if keys.dim() == 3:
        logits = torch.einsum("tbh,blh->tbl", query, keys) * scale
        if mask is not None:
            logits = logits.masked_fill(~mask[None], -1e9)
        return torch.einsum("tbl,bld->tbd", logits.softmax(-1), values)
    logits = torch.einsum("tbh,tbnh->tbn", query, keys) * scale
    return torch.einsum("tbn,tbnd->tbd", logits.softmax(-1), values)


def _first_step(value: Any) -> Any:
    """Drop the T = 1 axis of a step's outputs (dicts of per-task beliefs included)."""
    if isinstance(value, dict):
        return {k: _first_step(v) for k, v in value.items()}
    if isinstance(value, Tensor) and value.dim() > 0:
        return value[0]
    return value


class RecurrentPolicy(nn.Module, ABC):
    """Base of the learned VLN policies; subclasses define ``_forward`` over (T, B).

    State: ``{"rnn": (B, num_rnn_states, hidden_size)}`` plus ``"fusion"`` (n_tasks, B, H) when
    per-task belief modules are built.
    """

    uses_expert = False
    raw_obs: tuple[str, ...] = ()  # images a frozen-feature cache keeps beside the features
    num_rnn_states: int
    hidden_size: int

    def __init__(self, *, num_actions: int, instruction_encoder: nn.Module, visual_encoder: nn.Module,
                 ablate_instruction: bool, visual_dropout: float = 0.0) -> None:
        super().__init__()
        self.num_actions = int(num_actions)
        self.instruction_encoder = instruction_encoder
        self.visual_encoder = visual_encoder
        self.ablate_instruction = bool(ablate_instruction)
        if not 0.0 <= visual_dropout < 1.0:
            raise UserError(f"policy.visual_dropout must be in [0, 1), got {visual_dropout}")
        self.visual_dropout = float(visual_dropout)
        self.modalities: tuple[str, ...] = tuple(sorted(visual_encoder.output_sizes))
        self.fusion: nn.Module | None = None

    def _build_fusion(self, aux_cfg: Any, *, input_size: int, hidden_size: int, key_size: int) -> None:
        """Per-task belief modules replace the policy's last GRU when aux tasks ask for them."""
        self.fusion = build_fusion(aux_cfg or {}, input_size=input_size, hidden_size=hidden_size,
                                   key_size=key_size)

    # -- visual features ------------------------------------------------------------------------

    @property
    def _cache_mode(self) -> str | None:
        encoder = self.visual_encoder
        if getattr(encoder, "frozen_backbone", False) and hasattr(encoder, "from_frozen_features"):
            return "backbone"
        if not any(p.requires_grad for p in encoder.parameters()):
            return "whole"
        return None

    @property
    def visual_frozen(self) -> bool:
        """True when what the visual encoder computes can be stored instead of the images."""
        return self._cache_mode is not None

    def _encoder_outputs(self, flat: dict[str, Tensor]) -> dict[str, tuple[Tensor, Tensor]]:
        """The visual encoder on (N, ...) obs, from stored features where the trainer cached them."""
        stored = {k[len(FEATURE_PREFIX):]: v for k, v in flat.items() if k.startswith(FEATURE_PREFIX)}
        if not stored:
            return self.visual_encoder(flat)
        if self._cache_mode == "backbone":
            return self.visual_encoder.from_frozen_features(stored)
        return {m: (stored[f"{m}/spatial"], stored[f"{m}/pooled"]) for m in self.modalities}

    def _encode_visual(self, obs: dict[str, Tensor], valid: Tensor | None = None
                       ) -> dict[str, tuple[Tensor, Tensor]]:
        """(T, B, ...) obs -> {modality: (spatial (T, B, N, D), pooled (T, B, D))}.

        With ``valid`` the encoder sees only the real steps (padding is a third of a batch of
        whole episodes, and the CNN is most of the cost); padded positions get zeros.
        """
        steps, batch = next(iter(obs.values())).shape[:2]
        if valid is None or bool(valid.all()):
            out = self._encoder_outputs({k: v.flatten(0, 1) for k, v in obs.items()})
            result = {m: (out[m][0].unflatten(0, (steps, batch)), out[m][1].unflatten(0, (steps, batch)))
                      for m in self.modalities}
        else:
            out = self._encoder_outputs({k: v[valid] for k, v in obs.items()})
            result = {}
            for m in self.modalities:
                spatial, pooled = out[m]
                full_spatial = spatial.new_zeros(steps, batch, *spatial.shape[1:])
                full_pooled = pooled.new_zeros(steps, batch, *pooled.shape[1:])
                full_spatial[valid] = spatial
                full_pooled[valid] = pooled
                result[m] = (full_spatial, full_pooled)
        return self._environmental_dropout(result)

    def _environmental_dropout(self, visual: dict[str, tuple[Tensor, Tensor]]
                               ) -> dict[str, tuple[Tensor, Tensor]]:
        """While training, drop the same feature channels at every step of an episode.

        Dropout drawn afresh per step is noise the recurrent state averages away; one mask per
        episode (R2R-EnvDrop's "environmental dropout") makes the episode's views look like another
        house's, so a route learnt from every detail of how one house looks carries less. A
        sequence-mode call holds whole episodes, so its mask is per episode.
        """
        p = self.visual_dropout
        if not self.training or p == 0.0:
            return visual
        out = {}
        for m, (spatial, pooled) in visual.items():
            keep = torch.bernoulli(pooled.new_full((1, *pooled.shape[1:]), 1.0 - p)) / (1.0 - p)
            out[m] = (spatial * keep.unsqueeze(-2), pooled * keep)
        return out

    @torch.no_grad()
    def cache_visual(self, obs: dict[str, Tensor], chunk: int = 256) -> dict[str, Tensor]:
        """(T, B, ...) obs with the images replaced by what the frozen encoder (part) computes.

        Obs that hold no image are returned as they are: an episode the policy acted on was
        encoded frame by frame while it played (``encode_frames``), so whoever stores episodes
        need not know which rounds those were.
        """
        if (self._cache_mode is None or not any(m in obs for m in self.modalities)
                or any(k.startswith(FEATURE_PREFIX) for k in obs)):
            return obs
        steps, batch = next(iter(obs.values())).shape[:2]
        flat = {k: v.flatten(0, 1) for k, v in obs.items()}
        parts: dict[str, list[Tensor]] = {}
        was_training = self.training
        self.eval()  # the stored features must be the ones acting and evaluation compute
        for s in range(0, steps * batch, chunk):
            for name, value in self.encode_frames({k: v[s:s + chunk] for k, v in flat.items()}).items():
                parts.setdefault(name, []).append(value)
        self.train(was_training)
        return {k: torch.cat(v).unflatten(0, (steps, batch)) for k, v in parts.items()}

    @torch.no_grad()
    def encode_frames(self, obs: dict[str, Tensor]) -> dict[str, Tensor]:
        """(N, ...) obs -> what ``cache_visual`` stores for them, in the mode the policy is in.

        Acting calls it on every step's frames, already in eval mode: switching every module of a
        pretrained backbone to eval and back at each step cost more than the second pass over the
        frames that storing the acted-on features saves (benchmarks/README.md, "Collection").
        """
        if self._cache_mode == "backbone":
            features = self.visual_encoder.frozen_features(obs)
        else:
            out = self.visual_encoder(obs)
            features = {f"{m}/{part}": out[m][i] for m in self.modalities
                        for i, part in enumerate(("spatial", "pooled"))}
        kept = {k: v for k, v in obs.items() if k not in self.modalities or k in self.raw_obs}
        return {**kept, **{FEATURE_PREFIX + name: value for name, value in features.items()}}

    # -- the Policy protocol ----------------------------------------------------------------------

    def _instruction_features(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        features, mask = self.instruction_encoder(list(texts))
        if features.shape[1] == 0:  # an encoder that returns no token for an empty text
            features = features.new_zeros(features.shape[0], 1, features.shape[2])
            mask = torch.zeros(features.shape[0], 1, dtype=torch.bool, device=features.device)
        if self.ablate_instruction:
            features = torch.zeros_like(features)
        return features, mask.bool()

    def initial_state(self, batch_size: int) -> dict[str, Tensor]:
        device = next(self.parameters()).device
        state = {"rnn": torch.zeros(batch_size, self.num_rnn_states, self.hidden_size, device=device)}
        if self.fusion is not None:
            state["fusion"] = self.fusion.initial_state(batch_size, device)
        return state

    def step(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: dict[str, Tensor],
             prev_action: Tensor, not_done: Tensor) -> PolicyOutput:
        out = self._forward({k: v.unsqueeze(0) for k, v in obs.items()}, instruction, state,
                            prev_action.unsqueeze(0), not_done.unsqueeze(0), None)
        return PolicyOutput(out.logits[0], out.state, out.belief[0], out.visual[0], _first_step(out.extras))

    def sequence(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], prev_action: Tensor,
                 not_done: Tensor, valid: Tensor | None = None) -> PolicyOutput:
        return self._forward(obs, instruction, self.initial_state(not_done.shape[1]), prev_action,
                             not_done, valid)

    def _belief(self, gru: nn.GRU, x: Tensor, key: Tensor, state: dict[str, Tensor], not_done: Tensor,
                valid: Tensor | None, new_state: dict[str, Any], extras: dict[str, Any]) -> Tensor:
        """The policy's last recurrent layer, or the aux fusion of per-task beliefs in its place.

        Appends the GRU's last hidden state to ``new_state["rnn"]`` (a list, stacked by the caller).
        """
        if self.fusion is None:
            out, last = run_gru(gru, x, state["rnn"][:, len(new_state["rnn"])], not_done)
            new_state["rnn"].append(last)
            return out
        fused = self.fusion.sequence(x, key, not_done, state=state["fusion"], valid=valid)
        new_state["rnn"].append(state["rnn"][:, len(new_state["rnn"])])
        new_state["fusion"] = fused.state
        extras.update(self.fusion.extras(fused))
        return fused.fused

    @staticmethod
    def _stack_state(new_state: dict[str, Any]) -> dict[str, Tensor]:
        return {**new_state, "rnn": torch.stack(new_state["rnn"], 1)}

    def supervised_losses(self, extras: dict[str, Tensor], obs: dict[str, Tensor], valid: Tensor
                          ) -> dict[str, Tensor]:
        """Losses of the policy's own heads against labels the training obs carry, if any."""
        return {}

    @abstractmethod
    def _forward(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: dict[str, Tensor],
                 prev_action: Tensor, not_done: Tensor, valid: Tensor | None) -> PolicyOutput:
        """(T, B) inputs -> PolicyOutput with (T, B, ...) logits, belief, visual and extras."""
