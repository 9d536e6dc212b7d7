"""``RoomHead``: where, in the RGB frame, is a room of the type the instruction's goal stands in?

The rooms benchmark names the goal by its object and room ("... stop by the red lamp in the
kitchen") and each start has several goals in other rooms, so an agent that cannot tell which room
in view its words name walks to one of them at random. Learnt only from the policy's action loss,
that grounding stayed at chance (docs/agents.md, "The goal room in view"). The head splits it into
two problems, each with a dense label the training split's environments carry
(``vln.plugins.envs.rooms.labels``):

- a small CNN of its own classifies each cell of a grid over the frame into a room type (or
  "other": ceiling, nothing), trained against the share of the cell's pixels of each type;
- the instruction's BiLSTM states, pooled by a learnt query, classify the goal room's type.

Their product, ``p_goal`` (T, B, cells) = Σ_type P(cell shows type) · P(goal type), is what the
policy reads. Evaluation never sees a label: the head predicts both parts.

With ``next_room``, words the policy's state picks out at each step name the type of the next room
on the way (``next``, trained against the label ``next_type``), and ``p_next`` per cell is the
chance that the cell shows it: where the route goes on from here, not only where it ends.

With ``first_turn``, the words pooled by a query of their own name the way the route's first leg
lies from the start (``first``, trained against the label ``first_turn``: ahead, left, right,
behind). Without it the agent set off more than 45° from the route's first leg in 0.45 of the
unseen episodes, and at seed 0 as often as with its words blanked (docs/agents.md, "The first
turn").

With ``goal_object``, words pooled by a third query describe the goal's object, and each cell's
features, gated by them, say how much of the cell shows it (``p_object``, trained against the
share label ``goal_object``). The room's label is the same at its doorway and at the goal, and
without a cue of the object more than half of the agent's stopped failures ended in the goal's
room 3.0-4.3 m from the goal, 0.3-2.7 m past the doorway (docs/agents.md, "The goal's object").
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from vln.plugins.encoders.visual import SimpleCNN


class RoomHead(nn.Module):
    def __init__(self, text_size: int, num_types: int, grid: int, channels: int = 64,
                 next_room: bool = False, first_turn: bool = False, num_turns: int = 4,
                 goal_object: bool = False) -> None:
        super().__init__()
        self.num_types, self.grid = int(num_types), int(grid)
        self.cnn = SimpleCNN(3, (32, channels, channels))
        self.position = nn.Parameter(torch.randn(grid * grid, channels) * 0.1)
        self.cell_type = nn.Sequential(nn.Linear(channels, channels), nn.ReLU(),
                                       nn.Linear(channels, num_types + 1))
        self.query = nn.Parameter(torch.randn(text_size) * 0.1)
        self.goal_type = nn.Linear(text_size, num_types)
        self.next_type = nn.Linear(text_size, num_types) if next_room else None
        self.num_turns = int(num_turns) if first_turn else 0  # the classes of labels.FIRST_TURNS
        self.turn_query = nn.Parameter(torch.randn(text_size) * 0.1) if first_turn else None
        self.first_turn = nn.Linear(text_size, num_turns) if first_turn else None
        self.object_query = nn.Parameter(torch.randn(text_size) * 0.1) if goal_object else None
        self.object_key = nn.Linear(text_size, channels) if goal_object else None
        self.object_score = nn.Linear(channels, 1) if goal_object else None

    @property
    def num_cells(self) -> int:
        return self.grid * self.grid

    def features(self, rgb: Tensor) -> Tensor:
        """(N, H, W, 3) uint8 frames -> (N, cells, channels) features of each cell."""
        x = self.cnn(rgb.permute(0, 3, 1, 2).float() / 255.0)
        return F.adaptive_avg_pool2d(x, self.grid).flatten(2).transpose(1, 2) + self.position

    def object(self, features: Tensor, text: Tensor, text_mask: Tensor) -> Tensor:
        """(..., B, cells, channels) features and (B, L, D) instruction states -> (..., B, cells)
        logits of how much of each cell shows the goal's object."""
        words = self.object_key(_pool(text, text_mask, self.object_query))
        return self.object_score(features * words.unsqueeze(-2)).squeeze(-1)

    def goal(self, text: Tensor, text_mask: Tensor) -> Tensor:
        """(B, L, D) instruction states -> (B, num_types) logits of the goal room's type."""
        return self.goal_type(_pool(text, text_mask, self.query))

    def first(self, text: Tensor, text_mask: Tensor) -> Tensor:
        """(B, L, D) instruction states -> (B, num_turns) logits of the first leg's direction."""
        return self.first_turn(_pool(text, text_mask, self.turn_query))

    def forward(self, rgb: Tensor, text: Tensor, text_mask: Tensor, valid: Tensor | None
                ) -> dict[str, Tensor]:
        """(T, B, H, W, 3) frames -> ``room_types`` (T, B, cells, K + 1) and ``goal_type`` (B, K)
        logits, and ``p_goal`` (T, B, cells); with ``goal_object`` also ``object`` logits and
        ``p_object`` (T, B, cells). Padded steps (``valid`` False) are left zero."""
        steps, batch = rgb.shape[:2]
        if valid is None:
            features = self.features(rgb.flatten(0, 1)).unflatten(0, (steps, batch))
            cell_logits = self.cell_type(features)
        else:  # the real frames only: a product over padding too sums the gradients in another order
            real = self.features(rgb[valid])
            cell_logits = _padded(self.cell_type(real), valid)
            features = _padded(real, valid) if self.object_query is not None else None
        goal_logits = self.goal(text, text_mask)
        p_goal = self.chance(cell_logits.softmax(-1), goal_logits[None])
        out = {"room_types": cell_logits, "goal_type": goal_logits, "p_goal": p_goal}
        if self.first_turn is not None:
            out["first_turn"] = self.first(text, text_mask)
        if self.object_query is not None:
            out["object"] = self.object(features, text, text_mask)
            out["p_object"] = out["object"].sigmoid()
        return out

    def next(self, attended_text: Tensor, cell_logits: Tensor) -> dict[str, Tensor]:
        """(T, B, D) attended words and (T, B, cells, K + 1) cell logits -> ``next_type`` (T, B, K)
        logits and ``p_next`` (T, B, cells)."""
        next_logits = self.next_type(attended_text)
        return {"next_type": next_logits, "p_next": self.chance(cell_logits.softmax(-1), next_logits)}

    @staticmethod
    def chance(cell_types: Tensor, type_logits: Tensor) -> Tensor:
        """(..., cells, K + 1) per-cell room-type probabilities and (..., K) logits of one room's
        type -> (..., cells): the chance that each cell shows a room of that type."""
        return (cell_types[..., :type_logits.shape[-1]] * type_logits.softmax(-1).unsqueeze(-2)).sum(-1)

    @staticmethod
    def losses(cell_logits: Tensor, goal_logits: Tensor, room_types: Tensor, goal_type: Tensor,
               next_logits: Tensor | None = None, next_type: Tensor | None = None,
               turn_logits: Tensor | None = None, first_turn: Tensor | None = None,
               object_logits: Tensor | None = None, goal_object: Tensor | None = None) -> dict[str, Tensor]:
        """Cross-entropy of the (n, cells, K + 1) cell logits against the (n, g, g, K + 1) label
        shares, of the (B, K) goal logits against the (B,) goal room types, and, given them, of the
        (n, K) next-room logits against the (n,) next rooms' types, of the (B, num_turns)
        first-turn logits against the (B,) first turns and of the (n, cells) object logits
        against the (n, g, g) shares of the goal's object (binary, the share the target)."""
        target = room_types.flatten(1, 2).to(cell_logits.dtype)
        cells = -(target * cell_logits.log_softmax(-1)).sum(-1).mean()
        losses = {"room_types": cells, "goal_type": F.cross_entropy(goal_logits, goal_type.long())}
        if next_logits is not None:
            losses["next_type"] = F.cross_entropy(next_logits, next_type.long())
        if turn_logits is not None:
            losses["first_turn"] = F.cross_entropy(turn_logits, first_turn.long())
        if object_logits is not None:
            losses["goal_object"] = F.binary_cross_entropy_with_logits(
                object_logits, goal_object.flatten(1).to(object_logits.dtype))
        return losses


def _padded(real: Tensor, valid: Tensor) -> Tensor:
    """(n, ...) rows of the (T, B) steps where ``valid`` is True -> (T, B, ...), zero elsewhere."""
    out = real.new_zeros(*valid.shape, *real.shape[1:])
    out[valid] = real
    return out


def _pool(text: Tensor, text_mask: Tensor, query: Tensor) -> Tensor:
    """(B, L, D) instruction states pooled by a learnt (D,) query -> (B, D)."""
    weights = (text @ query).masked_fill(~text_mask, -1e9).softmax(-1)
    return (weights.unsqueeze(-1) * text).sum(1)


def pretrain(policy: Any, episodes: Any, optimizer: torch.optim.Optimizer, *, updates: int, frames: int,
             seed: int, bar: Any = None, sync: bool = False) -> float:
    """Train the room head alone on random labelled frames of ``episodes`` (an indexable of
    ``Rollout`` s); returns the last loss. ``sync``: average the gradients over the processes of
    a distributed run, as DDP would, so that every rank keeps the same weights.

    Learnt alongside the policy from the first update, the head's early noise is what the policy
    learns to read. The goal-match head this one replaced, fitted first on the first round's
    frames (which the expert acted), rose from an AUC of 0.73 to 0.87 on unseen houses
    (docs/agents.md, "The goal room in view").
    """
    head: RoomHead = policy.room_head
    rng = np.random.default_rng(seed)
    loss = torch.zeros(())
    for _ in range(updates):
        draw = rng.choice(len(episodes), size=min(8, len(episodes)), replace=False)
        chosen = [episodes[int(i)] for i in draw]
        # Every frame of the chosen rollouts' episodes (columns), by step and then column (the order
        # of a padded batch's valid.nonzero()), and the picked ones gathered alone: padding the
        # rollouts into one batch first was an eighth of an update.
        columns = [(r, c) for r, ep in enumerate(chosen) for c in range(ep.num_episodes)]
        lengths = [int(n) for ep in chosen for n in ep.lengths]
        steps = [(t, j) for t in range(max(lengths)) for j, n in enumerate(lengths) if t < n]
        picked = [steps[k] for k in rng.choice(len(steps), size=min(frames, len(steps)), replace=False)]
        frames_at = [(t, *columns[j]) for t, j in picked]
        starts = [(0, r, c) for r, c in columns]
        b = torch.tensor([j for _, j in picked])
        text, mask = policy.encode_instruction([s for ep in chosen for s in ep.instructions])
        features = head.features(_gather(chosen, "rgb", frames_at))
        words = {}
        if head.first_turn is not None:
            words.update(turn_logits=head.first(text, mask), first_turn=_gather(chosen, "first_turn", starts))
        if head.object_query is not None:
            words.update(object_logits=head.object(features, text[b], mask[b]),
                         goal_object=_gather(chosen, "goal_object", frames_at))
        cells, goal = _gather(chosen, "room_types", frames_at), _gather(chosen, "goal_type", starts)
        parts = head.losses(head.cell_type(features), head.goal(text, mask), cells, goal, **words)
        loss = sum(parts.values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if sync:
            for group in optimizer.param_groups:
                for param in group["params"]:
                    if param.grad is not None:
                        torch.distributed.all_reduce(param.grad)
                        param.grad /= torch.distributed.get_world_size()
        optimizer.step()
        if bar is not None:
            bar.advance()
            bar.set(loss=float(loss.detach()))
    return float(loss.detach())


def _gather(rollouts: list[Any], key: str, at: list[tuple[int, int, int]]) -> Tensor:
    """Observation ``key`` at (step, rollout, column) of each of ``at``, stacked."""
    return torch.stack([rollouts[r].obs[key][t, c] for t, r, c in at])
