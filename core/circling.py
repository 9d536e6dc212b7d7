"""``CirclingStop``: in evaluation, a lost agent stops instead of circling to the step limit.

Not VLN-CE's; a decoding rule beside greedy and sampled decoding (``eval.stop_when_circling``),
for any policy. A fifth to a third of the embedded benchmark's episodes ran to step 500: the
agent, lost in a room off the route, circles a few square metres, and nDTW counts every metre of
it (0.12-0.17 in those episodes, their best prefix 0.52-0.61; docs/agents.md, "Stopping when
circling"). The rule reads only what the agent did: it integrates the executed actions into a
pose (odometry, as a robot's wheels give it; the simulator's position is not read), counting a
MOVE_FORWARD as one ``forward_step`` along the heading unless the bump sensor (``blocked``) says
it moved less than half of it. When the positions after each of its last ``moves`` steps forward
(blocked ones too: pushing into a wall is circling on the spot) all lie within ``radius`` of
where it stands, the agent's next action is STOP. Steps forward, not steps, fill the window, so
turning on the spot to look around never fires it. Training's collection does not use it: DAgger
is to label the states of the agent's own loops, not to end them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from torch import Tensor

from vln.errors import UserError

DEFAULT_MOVES = 30  # what eval.stop_when_circling = null means where the benchmark walks


def from_config(cfg: Any, benchmark: Any) -> CirclingStop | None:
    """The eval config's rule: ``stop_when_circling`` steps forward within ``circling_radius`` m,
    with the benchmark's step length and turn angle; 0 = off; null = DEFAULT_MOVES where the
    benchmark walks in steps and turns (env=rooms, env=vlnce), off elsewhere (env=blocks)."""
    settings = getattr(benchmark, "settings", None)
    walks = hasattr(settings, "forward_step")
    moves = cfg.get("stop_when_circling")
    if moves is None:
        moves = DEFAULT_MOVES if walks else 0
    if int(moves) == 0:
        return None
    if not walks:
        raise UserError(f"eval.stop_when_circling needs a benchmark that walks in steps and turns "
                        f"(env=rooms, env=vlnce), not {benchmark.name}; set eval.stop_when_circling=0")
    return CirclingStop(int(moves), float(cfg.circling_radius), action_names=benchmark.action_names,
                        forward_step=settings.forward_step, turn_angle=settings.turn_angle)


class CirclingStop:
    def __init__(self, moves: int, radius: float, *, action_names: Sequence[str], forward_step: float,
                 turn_angle: float) -> None:
        names = list(action_names)
        for needed in ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT"):
            if needed not in names:
                raise UserError(f"eval.stop_when_circling needs the action {needed}; "
                                f"the benchmark has {names}")
        if moves < 1 or radius <= 0:
            raise UserError(f"eval.stop_when_circling must be >= 1 steps forward and "
                            f"eval.circling_radius > 0 m, got {moves} and {radius}")
        self.moves, self.radius = int(moves), float(radius)
        self.stop, self.forward = names.index("STOP"), names.index("MOVE_FORWARD")
        self.left, self.right = names.index("TURN_LEFT"), names.index("TURN_RIGHT")
        self.forward_step, self.turn = float(forward_step), math.radians(turn_angle)

    def initial_state(self, batch_size: int, device: torch.device | str) -> dict[str, Tensor]:
        """``pose`` (B, 3): x, z, heading since the episode's start; ``trail`` (B, moves + 1, 2): the
        positions after the last steps forward, NaN where there were fewer."""
        return {"pose": torch.zeros(batch_size, 3, device=device),
                "trail": torch.full((batch_size, self.moves + 1, 2), math.nan, device=device)}

    def update(self, state: dict[str, Tensor], prev_action: Tensor, blocked: Tensor | None, not_done: Tensor
               ) -> tuple[dict[str, Tensor], Tensor]:
        """Add the last executed action to the odometry; returns the new state and, per episode,
        whether it is circling. An episode's first step (``not_done`` False) starts from zero."""
        if blocked is None:
            raise UserError("eval.stop_when_circling needs the environment's 'blocked' observation "
                            "(env=rooms, env=vlnce); set eval.stop_when_circling=0")
        keep = not_done[:, None]
        pose = torch.where(keep, state["pose"], 0.0)
        trail = torch.where(keep[:, :, None], state["trail"], math.nan)
        going = not_done & (prev_action == self.forward)
        moved = going & ~blocked.bool()
        turn = (prev_action == self.left).float() - (prev_action == self.right).float()
        heading = pose[:, 2] + self.turn * turn * not_done.float()
        step = self.forward_step * moved.float()
        xz = pose[:, :2] + step[:, None] * torch.stack([-torch.sin(heading), -torch.cos(heading)], -1)
        pose = torch.cat([xz, heading[:, None]], -1)
        trail = torch.where(going[:, None, None], torch.cat([trail[:, 1:], xz[:, None]], 1), trail)
        spread = (trail - xz[:, None]).norm(dim=-1).amax(1)  # NaN until the window is full
        circling = going & (spread < self.radius)
        return {"pose": pose, "trail": trail}, circling

    def apply(self, logits: Tensor, circling: Tensor) -> Tensor:
        """STOP where circling: every other action's logit at -1e9 (not -inf: log_softmax stays finite)."""
        only_stop = torch.full_like(logits, -1e9)
        only_stop[:, self.stop] = 0.0
        return torch.where(circling[:, None], only_stop, logits)
