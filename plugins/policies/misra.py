"""The blocks-world agent of Misra, Langford and Artzi (2017), and its oracle-planner variant.

``MisraPolicy``: the stacked current + K previous images (15 channels) through a CNN (32 8x8
stride 4, 32 8x8 stride 4, 32 4x4 stride 2, each "same"-padded with ReLU, then affine to 200),
the instruction through 150-d word embeddings and an LSTM of 250 whose hidden states are averaged,
the previous action as a 24-d direction plus a 32-d block embedding; the 506-d concatenation goes
through W1 (506 x 120) and a ReLU, then a block head (20) and a direction head (4 + STOP). The
action distribution is pi(b, d) = p_b * p_d over the 81 actions, pi(STOP) = p_d(STOP), so its
logits are log p_b + log p_d. With ``head: q`` a linear 120 -> 81 gives Q-values instead (DQN).
Images are standardised per stack (zero mean, unit variance), as the original agent does.

Initialisation (appendix C.2, as in the released agent): truncated normals with std 0.005 for
the convolutions and 0.004 for the image projection, normals with std 0.01 for W1 and the heads
and 0.001 for the previous-action embeddings, N(0, 1) word vectors (zero for padding and unknown
words), Glorot-uniform LSTM weights with forget-gate bias 1; every other bias 0.

The policy is Markov in its observation (the history is in the image stack), so its recurrent
state is empty and ``sequence`` is ``step`` over flattened (T, B) steps; the belief for auxiliary
tasks is the 120-d hidden layer and the visual embedding the 200-d image vector.

``OraclePlannerPolicy``: the same encoders predict, at the first step, which block to move
(20-way) and its target (x, z); an oracle planner (the environment's A* on the lattice, reading
the true block positions from observation ``blocks``) then moves that block to the reachable
point closest to the prediction and stops.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vln.errors import UserError
from vln.interfaces import PolicyOutput

PAD, UNK = "<pad>", "<unk>"
_TOKEN = re.compile(r"[a-z]+|\d+|[^\sa-z\d]")
NEG = -1e9  # logit of an action the oracle planner does not take


def tokenize(text: str) -> list[str]:
    """Lower-cased words, numbers and punctuation marks (Misra's agent used NLTK's tokenizer)."""
    return _TOKEN.findall(text.lower())


def build_vocabulary(texts: Sequence[str], min_count: int = 1) -> list[str]:
    """PAD and UNK, then every token seen ``min_count`` times, most frequent first (ties sorted)."""
    counts = Counter(tok for text in texts for tok in tokenize(text))
    words = sorted((w for w, c in counts.items() if c >= min_count), key=lambda w: (-counts[w], w))
    return [PAD, UNK, *words]


def _trunc_normal_(tensor: Tensor, std: float) -> None:
    nn.init.trunc_normal_(tensor, std=std, a=-2 * std, b=2 * std)  # TF's truncated_normal


def standardize(images: Tensor) -> Tensor:
    """TF's per_image_standardization over each stack: (x - mean) / max(std, 1 / sqrt(size))."""
    n = images[0].numel()
    flat = images.reshape(images.shape[0], 1, n)
    mean = flat.sum(2, keepdim=True) / n
    # E[x^2] by a batched dot product: one BLAS pass, far faster on CPU than torch.std
    var = (torch.bmm(flat, flat.transpose(1, 2)) / n - mean * mean).clamp_(min=0.0)
    scale = var.sqrt_().clamp_(min=n ** -0.5)
    shape = (-1,) + (1,) * (images.dim() - 1)
    return images.sub(mean.view(shape)).div_(scale.view(shape))


class MisraEncoder(nn.Module):
    """Text, image and previous-action embeddings and W1: what both blocks policies share."""

    def __init__(self, cfg: Any, vocabulary: Sequence[str], *, image_size: int, frames: int,
                 num_blocks: int, num_directions: int) -> None:
        super().__init__()
        self.vocabulary = list(vocabulary)
        self.index = {w: i for i, w in enumerate(self.vocabulary)}
        self.num_blocks, self.num_directions = num_blocks, num_directions
        self.frames, self.image_size = frames, image_size
        word_dim, text_dim = int(cfg.word_dim), int(cfg.text_hidden)
        self.embedding = nn.Embedding(len(self.vocabulary), word_dim, padding_idx=0)
        self.lstm = nn.LSTM(word_dim, text_dim, batch_first=True)
        self.cnn = nn.Sequential(
            nn.Conv2d(3 * frames, 32, 8, stride=4, padding=2), nn.ReLU(),
            nn.Conv2d(32, 32, 8, stride=4, padding=3), nn.ReLU(),
            nn.Conv2d(32, 32, 4, stride=2, padding=1), nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.cnn(torch.zeros(1, 3 * frames, image_size, image_size)).shape[1]
        self.cnn.to(memory_format=torch.channels_last)
        self.image_linear = nn.Linear(flat, int(cfg.image_hidden))
        # previous action: 4 directions + STOP + "none yet"; blocks + "none"
        self.direction_embedding = nn.Embedding(num_directions + 2, int(cfg.direction_dim))
        self.block_embedding = nn.Embedding(num_blocks + 1, int(cfg.block_dim))
        joint = int(cfg.image_hidden) + text_dim + int(cfg.direction_dim) + int(cfg.block_dim)
        self.w1 = nn.Linear(joint, int(cfg.hidden))
        self.image_size_out, self.hidden_size = int(cfg.image_hidden), int(cfg.hidden)
        self._init()

    def _init(self) -> None:
        for module in self.cnn:
            if isinstance(module, nn.Conv2d):
                _trunc_normal_(module.weight, 0.005)
                nn.init.zeros_(module.bias)
        _trunc_normal_(self.image_linear.weight, 0.004)
        nn.init.zeros_(self.image_linear.bias)
        nn.init.normal_(self.w1.weight, std=0.01)
        nn.init.zeros_(self.w1.bias)
        nn.init.normal_(self.direction_embedding.weight, std=0.001)
        nn.init.normal_(self.block_embedding.weight, std=0.001)
        with torch.no_grad():
            nn.init.normal_(self.embedding.weight)
            self.embedding.weight[:2] = 0.0  # padding and unknown words
            h = self.lstm.hidden_size
            for name, param in self.lstm.named_parameters():
                if name.startswith("weight"):
                    for gate in range(4):
                        nn.init.xavier_uniform_(param[gate * h:(gate + 1) * h])
                else:
                    param.zero_()
                    if name.startswith("bias_ih"):
                        param[h:2 * h] = 1.0  # forget gate (PyTorch's gate order: i, f, g, o)

    # the vocabulary travels with the weights, so a checkpoint cannot meet the wrong word ids
    def get_extra_state(self) -> dict[str, Any]:
        return {"vocabulary": self.vocabulary}

    def set_extra_state(self, state: dict[str, Any]) -> None:
        if list(state.get("vocabulary", [])) != self.vocabulary:
            raise UserError("misra checkpoint: its word vocabulary differs from the one built from this "
                            "benchmark's training split (another decoration filter or max_episodes?)")

    def encode_text(self, texts: Sequence[str]) -> Tensor:
        """(B, 250): the mean LSTM hidden state over each instruction's tokens."""
        device = self.embedding.weight.device
        ids = [[self.index.get(t, 1) for t in tokenize(text)] or [1] for text in texts]
        lengths = torch.tensor([len(x) for x in ids])
        padded = torch.zeros(len(ids), int(lengths.max()), dtype=torch.long)
        for i, x in enumerate(ids):
            padded[i, :len(x)] = torch.tensor(x)
        packed = nn.utils.rnn.pack_padded_sequence(self.embedding(padded.to(device)), lengths,
                                                   batch_first=True, enforce_sorted=False)
        outputs, _ = self.lstm(packed)
        outputs, _ = nn.utils.rnn.pad_packed_sequence(outputs, batch_first=True)  # zeros on padding
        return outputs.sum(1) / lengths.to(device)[:, None].float()

    def encode_image(self, rgb: Tensor) -> Tensor:
        """(N, frames, H, W, 3) uint8 -> (N, 200)."""
        n, size = rgb.shape[0], self.image_size
        if tuple(rgb.shape[1:]) != (self.frames, size, size, 3):
            raise UserError(f"misra: obs rgb must be (N, {self.frames}, {size}, {size}, 3) "
                            f"(env history + 1 frames of image_size), got {tuple(rgb.shape)}")
        # frames side by side on the channel axis, in channels-last memory (2x faster convs on CPU)
        x = standardize(rgb.permute(0, 2, 3, 1, 4).reshape(n, size, size, 3 * self.frames).float())
        return self.image_linear(self.cnn(x.permute(0, 3, 1, 2)))

    def embed_previous(self, prev_action: Tensor, not_done: Tensor) -> Tensor:
        stop = self.num_blocks * self.num_directions
        direction = torch.where(prev_action == stop, self.num_directions, prev_action % self.num_directions)
        block = torch.where(prev_action == stop, self.num_blocks, prev_action // self.num_directions)
        direction = torch.where(not_done, direction, self.num_directions + 1)
        block = torch.where(not_done, block, self.num_blocks)
        return torch.cat([self.direction_embedding(direction), self.block_embedding(block)], -1)

    def forward(self, rgb: Tensor, text: Tensor, prev_action: Tensor,
                not_done: Tensor) -> tuple[Tensor, Tensor]:
        """Flat (N, ...) inputs -> hidden (N, 120), image embedding (N, 200)."""
        image = self.encode_image(rgb)
        joint = torch.cat([image, text, self.embed_previous(prev_action, not_done)], -1)
        return F.relu(self.w1(joint)), image


def _flatten_steps(obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], prev_action: Tensor,
                   not_done: Tensor, valid: Tensor | None
                   ) -> tuple[Tensor, dict[str, Tensor], Tensor, Tensor, Tensor]:
    """(T, B) steps -> the flat indices worth computing (padding skipped) and their inputs."""
    steps, batch = not_done.shape
    keep = (valid if valid is not None else torch.ones_like(not_done)).reshape(-1).nonzero(as_tuple=True)[0]
    flat_obs = {k: v.reshape(steps * batch, *v.shape[2:])[keep] for k, v in obs.items()}
    text = instruction[0][:, 0].unsqueeze(0).expand(steps, -1, -1).reshape(steps * batch, -1)[keep]
    return keep, flat_obs, text, prev_action.reshape(-1)[keep], not_done.reshape(-1)[keep]


def _scatter(values: Tensor, keep: Tensor, shape: tuple[int, int]) -> Tensor:
    out = values.new_zeros(shape[0] * shape[1], *values.shape[1:])
    out[keep] = values
    return out.view(*shape, *values.shape[1:])


class MisraPolicy(nn.Module):
    uses_expert = False
    markov = True  # no recurrent state: trainers may compute just the steps they need

    def __init__(self, cfg: Any, vocabulary: Sequence[str], *, image_size: int, frames: int,
                 num_blocks: int = 20, num_directions: int = 4) -> None:
        super().__init__()
        if cfg.head not in ("factored", "q"):
            raise UserError(f"policy.head must be factored or q, got '{cfg.head}'")
        self.encoder = MisraEncoder(cfg, vocabulary, image_size=image_size, frames=frames,
                                    num_blocks=num_blocks, num_directions=num_directions)
        self.num_blocks, self.num_directions = num_blocks, num_directions
        self.num_actions = num_blocks * num_directions + 1
        self.belief_size, self.visual_size = self.encoder.hidden_size, self.encoder.image_size_out
        self.head = str(cfg.head)
        if self.head == "factored":
            self.block_head = nn.Linear(self.belief_size, num_blocks)
            self.direction_head = nn.Linear(self.belief_size, num_directions + 1)
            heads = [self.block_head, self.direction_head]
        else:
            self.q_head = nn.Linear(self.belief_size, self.num_actions)
            heads = [self.q_head]
        for head in heads:
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)

    def reset_direction_head(self) -> None:
        """Re-draw the direction head (what Misra's RL trainers do after their supervised start)."""
        nn.init.normal_(self.direction_head.weight, std=0.01)
        nn.init.zeros_(self.direction_head.bias)

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        text = self.encoder.encode_text(texts)
        return text.unsqueeze(1), torch.ones(len(texts), 1, dtype=torch.bool, device=text.device)

    def initial_state(self, batch_size: int) -> Tensor:
        return torch.zeros(batch_size, 0)

    def _logits(self, hidden: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
        if self.head == "q":
            return self.q_head(hidden), {}
        block = F.log_softmax(self.block_head(hidden), -1)
        direction = F.log_softmax(self.direction_head(hidden), -1)
        moves = (block[:, :, None] + direction[:, None, :self.num_directions]).flatten(1)
        logits = torch.cat([moves, direction[:, self.num_directions:]], -1)
        return logits, {"block_log_probs": block, "direction_log_probs": direction}

    def _flat(self, obs: dict[str, Tensor], text: Tensor, prev_action: Tensor, not_done: Tensor
              ) -> tuple[Tensor, Tensor, Tensor, dict[str, Tensor]]:
        hidden, image = self.encoder(obs["rgb"], text, prev_action, not_done)
        logits, extras = self._logits(hidden)
        return logits, hidden, image, extras

    def step(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: Any,
             prev_action: Tensor, not_done: Tensor) -> PolicyOutput:
        logits, hidden, image, extras = self._flat(obs, instruction[0][:, 0], prev_action, not_done)
        return PolicyOutput(logits, state, hidden, image, extras)

    def sequence(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], prev_action: Tensor,
                 not_done: Tensor, valid: Tensor | None = None) -> PolicyOutput:
        shape = tuple(not_done.shape)
        keep, flat_obs, text, prev, nd = _flatten_steps(obs, instruction, prev_action, not_done, valid)
        logits, hidden, image, extras = self._flat(flat_obs, text, prev, nd)
        return PolicyOutput(_scatter(logits, keep, shape), None, _scatter(hidden, keep, shape),
                            _scatter(image, keep, shape),
                            {k: _scatter(v, keep, shape) for k, v in extras.items()})


class OraclePlannerPolicy(nn.Module):
    """Predicts (block, target) once per episode; the lattice A* executes it."""

    uses_expert = False

    def __init__(self, cfg: Any, vocabulary: Sequence[str], *, image_size: int, frames: int, rules: Any,
                 horizon: int, num_blocks: int = 20, num_directions: int = 4) -> None:
        super().__init__()
        self.encoder = MisraEncoder(cfg, vocabulary, image_size=image_size, frames=frames,
                                    num_blocks=num_blocks, num_directions=num_directions)
        self.num_blocks, self.num_directions = num_blocks, num_directions
        self.num_actions = num_blocks * num_directions + 1
        self.belief_size, self.visual_size = self.encoder.hidden_size, self.encoder.image_size_out
        self.block_head = nn.Linear(self.belief_size, num_blocks)
        self.target_head = nn.Linear(self.belief_size, 2)
        for head in (self.block_head, self.target_head):
            nn.init.normal_(head.weight, std=0.01)
            nn.init.zeros_(head.bias)
        self.rules, self.horizon = rules, int(horizon)

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Tensor, Tensor]:
        text = self.encoder.encode_text(texts)
        return text.unsqueeze(1), torch.ones(len(texts), 1, dtype=torch.bool, device=text.device)

    def initial_state(self, batch_size: int) -> Tensor:
        return torch.zeros(batch_size, 3)  # predicted block, target x, target z

    def predict(self, obs: dict[str, Tensor], text: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Block logits (N, 20), target (N, 2) in metres, hidden, image embedding: from the first step,
        so the previous action is always "none"."""
        n = text.shape[0]
        none = torch.zeros(n, dtype=torch.bool, device=text.device)
        prev = torch.zeros(n, dtype=torch.long, device=text.device)
        hidden, image = self.encoder(obs["rgb"], text, prev, none)
        return self.block_head(hidden), self.target_head(hidden), hidden, image

    def step(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], state: Tensor,
             prev_action: Tensor, not_done: Tensor) -> PolicyOutput:
        """Predict where episodes begin (only there: the network runs once per episode), then plan.
        The belief and visual embedding are those of the prediction, zero on the other steps."""
        if "blocks" not in obs:
            raise UserError("policy=oracle_planner needs observation 'blocks' (the blocks env's true state)")
        text = instruction[0][:, 0]
        n = text.shape[0]
        state = state.to(text.device).clone()
        hidden = text.new_zeros(n, self.belief_size)
        image = text.new_zeros(n, self.visual_size)
        block_logits = text.new_zeros(n, self.num_blocks)
        target = text.new_zeros(n, 2)
        fresh = (~not_done).nonzero(as_tuple=True)[0]
        if fresh.numel():
            logits_f, target_f, hidden[fresh], image[fresh] = self.predict(
                {"rgb": obs["rgb"][fresh]}, text[fresh])
            block_logits[fresh], target[fresh] = logits_f, target_f
            state[fresh] = torch.cat([logits_f.argmax(-1, keepdim=True).float(), target_f], -1)
        logits = torch.full((n, self.num_actions), NEG, device=text.device)
        blocks = obs["blocks"].detach().cpu().numpy().astype(np.float64)
        for i, (block, x, z) in enumerate(state.detach().cpu().numpy().tolist()):
            logits[i, self._plan(blocks[i], int(block), np.array([x, z]))] = 0.0
        return PolicyOutput(logits, state, hidden, image, {"block_logits": block_logits, "target": target})

    def _plan(self, blocks: np.ndarray, block: int, target: np.ndarray) -> int:
        from vln.plugins.envs.blocks import world

        positions = blocks[blocks[:, 2] > 0.5, :2]
        if block >= positions.shape[0]:
            return self.num_actions - 1  # the predicted block is not on this table: STOP
        moves = world.plan_block(positions, block, target, self.rules, max_moves=self.horizon - 1)
        return moves[0] if moves else self.num_actions - 1

    def sequence(self, obs: dict[str, Tensor], instruction: tuple[Tensor, Tensor], prev_action: Tensor,
                 not_done: Tensor, valid: Tensor | None = None) -> PolicyOutput:
        """Step by step: the plan at t depends on the prediction made where the episode began."""
        state = self.initial_state(not_done.shape[1])
        outs = [self.step({k: v[t] for k, v in obs.items()}, instruction, state, prev_action[t], not_done[t])
                for t in range(not_done.shape[0])]
        for out in outs:
            state = out.state
        return PolicyOutput(torch.stack([o.logits for o in outs]), state,
                            torch.stack([o.belief for o in outs]), torch.stack([o.visual for o in outs]),
                            {k: torch.stack([o.extras[k] for o in outs]) for k in outs[0].extras})


def _vocabulary(cfg: Any, benchmark: Any) -> list[str]:
    texts = [ep.instruction for ep in benchmark.episodes(benchmark.train_split)]
    return build_vocabulary(texts, int(cfg.min_count))


def _blocks_benchmark(benchmark: Any, name: str) -> Any:
    if getattr(benchmark, "name", None) != "blocks":
        raise UserError(f"policy={name} is the blocks-world agent; use it with env=blocks "
                        f"(got env={getattr(benchmark, 'name', benchmark)})")
    return benchmark.config


def factory(cfg: Any, *, benchmark: Any, **_: Any) -> MisraPolicy:
    env_cfg = _blocks_benchmark(benchmark, "misra")
    return MisraPolicy(cfg, _vocabulary(cfg, benchmark), image_size=int(env_cfg.image_size),
                       frames=int(env_cfg.history) + 1, num_blocks=benchmark.num_blocks,
                       num_directions=benchmark.num_directions)


def oracle_planner_factory(cfg: Any, *, benchmark: Any, **_: Any) -> OraclePlannerPolicy:
    from vln.plugins.envs.blocks import world

    env_cfg = _blocks_benchmark(benchmark, "oracle_planner")
    side = float(benchmark.episodes(benchmark.train_split)[0].side_length)
    rules = world.Rules(side, float(env_cfg.step_size), float(env_cfg.table_half),
                        float(env_cfg.collision_tolerance))
    return OraclePlannerPolicy(cfg, _vocabulary(cfg, benchmark), image_size=int(env_cfg.image_size),
                               frames=int(env_cfg.history) + 1, rules=rules,
                               horizon=int(env_cfg.horizon), num_blocks=benchmark.num_blocks,
                               num_directions=benchmark.num_directions)
