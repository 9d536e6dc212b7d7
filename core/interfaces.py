"""The contracts between components, written down once so plugins from different authors fit.

These are structural (``typing.Protocol``): a plugin never has to import or subclass them. Shapes
use B = batch (environments or episodes), T = time, L = instruction tokens, N = spatial cells.
Modules that need torch import it lazily; annotations here are strings so ``vln --help`` never
imports torch.

Observation contract of the VLN environments (``env=rooms``, ``env=vlnce``):
  obs  ``rgb`` (H, W, 3) uint8, ``depth`` (H, W, 1) float32 in [0, 1] (VLN-CE normalisation),
       ``blocked`` int 0/1 (the last MOVE_FORWARD moved less than half a step: a bump sensor, not
       VLN-CE's), ``instruction`` str (a gymnasium ``Text`` space).
  info every step (and at reset): ``expert_action`` int (shortest-path follower; left out when
       the env's ``compute_expert`` attribute is False, as evaluation sets it for policies that
       do not read it), ``geodesic_distance`` float (metres to goal), ``episode_id`` str,
       ``instruction_id`` str.
  info at episode end (``terminated`` on STOP, ``truncated`` at ``max_steps``): ``metrics``
       dict (ne, sr, os, pl, spl, ndtw, sdtw) and ``path`` list of [x, y, z].
  actions: 0 STOP, 1 MOVE_FORWARD, 2 TURN_LEFT, 3 TURN_RIGHT (+ 4 LOOK_UP, 5 LOOK_DOWN for RxR).
The blocks environment keeps the same info keys with its own metrics (``distance_error``).
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from vln.errors import UserError


class Episode(Protocol):
    """What every benchmark's episodes expose to encoders and trainers."""

    episode_id: str
    instruction_id: str
    instruction: str


class Benchmark(Protocol):
    """What an env plugin's factory returns: the splits and a way to make gymnasium envs over them."""

    name: str
    action_names: tuple[str, ...]
    train_split: str
    eval_splits: tuple[str, ...]
    table_metrics: tuple[str, ...]  # default columns of `vln table`; first is the selection metric

    def episodes(self, split: str) -> Sequence[Episode]: ...

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, seed: int = 0,
                 shuffle: bool = False) -> Any:
        """A ``gymnasium.Env`` that cycles over episodes ``rank::world`` of ``split`` on each reset.

        A benchmark whose envs also play ``reset(options={"episode_index": i})`` (episode i of the
        split) says so with a class attribute ``plays_episode_index = True``: evaluation then
        deals the split's episodes to whichever sub-environment is free."""
        ...


def stop_action(action_names: Sequence[str], needed_by: str) -> int:
    """The index of STOP in a benchmark's actions, found by name (the blocks world's is 80 of 81),
    or a one-line error naming what needed it."""
    names = list(action_names)
    if "STOP" not in names:
        raise UserError(f"{needed_by} needs a STOP action; the benchmark has {names} (no STOP)")
    return names.index("STOP")


class InstructionEncoder(Protocol):
    """``torch.nn.Module``: texts -> token features (B, L, D) and mask (B, L) (True = real token)."""

    output_size: int

    def __call__(self, texts: Sequence[str]) -> tuple[Any, Any]: ...


class VisualEncoder(Protocol):
    """``torch.nn.Module``: batched obs tensors -> {modality: (spatial (B, N, D), pooled (B, D))}."""

    output_sizes: dict[str, int]

    def __call__(self, obs: dict[str, Any]) -> dict[str, tuple[Any, Any]]: ...


class PolicyOutput(NamedTuple):
    """``logits`` (..., A); ``state`` recurrent state; ``belief`` (..., H) and ``visual`` (..., D)
    are what auxiliary tasks learn from; ``extras`` holds anything else (progress, fusion weights)."""

    logits: Any
    state: Any
    belief: Any
    visual: Any
    extras: dict[str, Any]


class Policy(Protocol):
    """``torch.nn.Module``. ``step`` acts (B,); ``sequence`` trains over padded episodes (T, B).

    ``obs`` holds tensors only (``rgb`` uint8, ``depth`` float); the instruction comes separately,
    encoded once per episode by ``encode_instruction`` so frozen encoders are not re-run each step.
    ``not_done`` (B,) / (T, B) is False where an episode starts, so recurrent state resets there.
    """

    num_actions: int
    belief_size: int
    visual_size: int

    def encode_instruction(self, texts: Sequence[str]) -> tuple[Any, Any]: ...

    def initial_state(self, batch_size: int) -> Any: ...

    def step(self, obs: dict[str, Any], instruction: tuple[Any, Any], state: Any,
             prev_action: Any, not_done: Any) -> PolicyOutput: ...

    def sequence(self, obs: dict[str, Any], instruction: tuple[Any, Any], prev_action: Any,
                 not_done: Any) -> PolicyOutput: ...


class AuxTask(Protocol):
    """``torch.nn.Module`` computing a self-supervised loss over a rollout of T steps and B episodes.

    beliefs (T, B, H), visual (T, B, D), actions (T, B) long, not_done (T, B) bool (False at the
    first step of an episode), valid (T, B) bool (False on padding). Returns the unweighted loss
    (a scalar tensor, 0 when everything is masked) and scalars to log. The trainer adds
    ``loss_factor * loss``.
    """

    loss_factor: float
    num_steps: int
    subsample_rate: float

    def loss(self, beliefs: Any, visual: Any, actions: Any, not_done: Any, valid: Any,
             extras: dict[str, Any]) -> tuple[Any, dict[str, float]]: ...


class Logger(Protocol):
    def log_config(self, config: dict[str, Any]) -> None: ...

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None: ...

    def log_artifact(self, path: Path, name: str | None = None) -> None: ...

    def finish(self) -> None: ...


class Progress(Protocol):
    def __call__(self, total: int | None, description: str) -> AbstractContextManager[Any]: ...


@dataclass
class TrainContext:
    """Everything a trainer's ``fit`` needs; built by ``vln.experiment.run``."""

    cfg: Any  # the whole composed DictConfig
    benchmark: Benchmark
    policy: Any
    aux_tasks: dict[str, AuxTask]
    logger: Logger
    run_dir: Path
    checkpoints: Any  # vln.checkpoints.CheckpointManager
    seed: int
    device: str = "cpu"
    extras: dict[str, Any] = field(default_factory=dict)


class Trainer(Protocol):
    def fit(self, ctx: TrainContext) -> None: ...

