"""The blocks-world gymnasium environment and the ``blocks`` benchmark.

Observation (a dict):
  ``rgb``         (K + 1, S, S, 3) uint8, the K = 4 previous renders (zeros before the episode
                  began, as in Misra's agent) and the current one last.
  ``blocks``      (20, 3) float32 x, z, present: the true state, read only by the oracle planner.
  ``instruction`` the instruction text (gymnasium ``Text``).
Actions: ``4 * block + direction`` (north +x, south -x, east -z, west +z) and STOP = 80.

Reward (Misra's "full" setting): STOP +1 within one block length of the goal (distance error < 1),
-1 otherwise; -delta for every other action; -1 for a failed move, unshaped. Shaping adds
F1 = phi1(s') - phi1(s), phi1 = -distance error, and F2 = phi2(s, a) - phi2(s_prev, a_prev),
phi2 = 1 when the instructed block is within one block length of a demonstration point and the
action is the demonstration's there, else -delta_f (phi2 before the first action: -delta_f).

Info at reset and every step: ``expert_action`` (the A* demonstration while the agent follows it,
re-planned from the current state once it deviates), ``geodesic_distance`` (metres the expert
still moves), ``distance_error``, ``episode_id``, ``instruction_id``; after a step also
``failed`` and ``reward_terms``; at the end ``metrics`` ({"distance_error": x}) and ``path`` (the
[x, y, z] of the instructed block after every step, start first).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from vln.errors import UserError
from vln.plugins.envs.blocks import SHAPING, BlocksConfig
from vln.plugins.envs.blocks import world as W
from vln.plugins.envs.blocks.data import (
    CHARSET,
    MAX_BLOCKS,
    MAX_INSTRUCTION_CHARS,
    SPLIT_FILES,
    BlocksEpisode,
    load_split,
    resolve_data_dir,
)
from vln.plugins.envs.blocks.render import Renderer

NUM_ACTIONS = MAX_BLOCKS * W.NUM_DIRECTIONS + 1
STOP = NUM_ACTIONS - 1
ACTION_NAMES = (*(f"BLOCK{b + 1}_{d.upper()}" for b in range(MAX_BLOCKS) for d in W.DIRECTION_NAMES), "STOP")
GYM_ID = "vln/Blocks-v0"


def as_config(cfg: Any) -> BlocksConfig:
    """A typed copy of an OmegaConf node, dict or BlocksConfig (extra keys such as ``name`` ignored)."""
    if cfg is None:
        return BlocksConfig()
    if isinstance(cfg, BlocksConfig):
        return cfg
    names = {f.name for f in dataclasses.fields(BlocksConfig)}
    values = {k: cfg[k] for k in names if k in cfg}
    if "eval_splits" in values:
        values["eval_splits"] = list(values["eval_splits"])
    config = BlocksConfig(**values)
    if config.reward_shaping not in SHAPING:
        raise UserError(f"env.reward_shaping must be one of {', '.join(SHAPING)}, "
                        f"got '{config.reward_shaping}'")
    if config.horizon < 1 or config.history < 0 or config.image_size < 16:
        raise UserError("env: horizon must be >= 1, history >= 0 and image_size >= 16")
    return config


class BlocksEnv(gymnasium.Env):
    """Cycles over episodes ``rank::world`` of a split; one instruction per episode."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, split: str = "dev", *, config: Any = None,
                 episodes: Sequence[BlocksEpisode] | None = None, data_dir: str | Path | None = None,
                 rank: int = 0, world: int = 1, seed: int = 0, shuffle: bool = False,
                 render_mode: str | None = None) -> None:
        self.config = as_config(config)
        if episodes is None:
            root = Path(data_dir) if data_dir is not None else resolve_data_dir(self.config.data_dir, None)
            episodes = load_split(root, split, self.config.decoration)
        self.split = split
        self.episodes = list(episodes)[rank::world]
        if not self.episodes:
            raise UserError(f"blocks split '{split}' has no episodes for rank {rank} of {world}")
        self.render_mode = render_mode
        self.shuffle = shuffle
        self._seed = seed
        self._order_rng = np.random.default_rng(seed)
        self._order: list[int] = []
        self._next = 0
        c = self.config
        self._shaping_f1 = c.reward_shaping in ("full", "f1")
        self._shaping_f2 = c.reward_shaping in ("full", "f2")
        self._renderers: dict[float, Renderer] = {}
        s = c.image_size
        bound = max(c.table_half, 1.0)  # x, z stay on the table; the presence flag is 0 or 1
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (c.history + 1, s, s, 3), np.uint8),
            "blocks": spaces.Box(-bound, bound, (MAX_BLOCKS, 3), np.float32),
            "instruction": spaces.Text(MAX_INSTRUCTION_CHARS, min_length=1, charset=CHARSET),
        })
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.episode: BlocksEpisode | None = None

    # -- episode bookkeeping -------------------------------------------------------------------

    def _pick(self, options: dict[str, Any] | None) -> BlocksEpisode:
        if options and "episode_id" in options:
            for ep in self.episodes:
                if ep.episode_id == options["episode_id"]:
                    return ep
            raise UserError(f"blocks split '{self.split}': no episode '{options['episode_id']}' in this env")
        if self._next >= len(self._order):
            self._order = list(range(len(self.episodes)))
            if self.shuffle:
                self._order_rng.shuffle(self._order)
            self._next = 0
        ep = self.episodes[self._order[self._next]]
        self._next += 1
        return ep

    def _renderer(self, side: float) -> Renderer:
        if side not in self._renderers:
            self._renderers[side] = Renderer(self.config.image_size, self.config.table_half, side, MAX_BLOCKS)
        return self._renderers[side]

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None:  # a seeded reset restarts the cycle, so evaluation is repeatable
            self._order_rng = np.random.default_rng(seed)
            self._order, self._next = [], 0
        ep = self.episode = self._pick(options)
        c = self.config
        self.rules = W.Rules(ep.side_length, c.step_size, c.table_half, c.collision_tolerance)
        self.positions = ep.start.copy()
        self.t = 0
        moves, self.demo_points = W.demonstration(ep.start, ep.goal, ep.block, self.rules,
                                                  max_moves=c.horizon - 1)
        self.demo_actions = [*moves, STOP]
        self.plan = list(moves)
        self.phi2_prev = -c.delta_f
        self.path = [self._xyz()]
        blank = np.zeros((c.image_size, c.image_size, 3), np.uint8)
        self.frames = deque([blank] * c.history, maxlen=c.history + 1)
        self.frames.append(self._render_state())
        return self._obs(), self._info()

    def step(self, action: int):
        if self.episode is None:
            raise UserError("blocks env: call reset() before step()")
        action = int(action)
        if not 0 <= action < NUM_ACTIONS:
            raise UserError(f"blocks env: action {action} outside 0..{STOP}")
        c, ep = self.config, self.episode
        self.t += 1
        before = self.positions
        failed, terminated = False, action == STOP
        if terminated:
            base = 1.0 if W.distance_error(before, ep.goal, ep.side_length) < 1.0 else -1.0
            after = before
        else:
            moved = W.try_move(before, action // W.NUM_DIRECTIONS, action % W.NUM_DIRECTIONS, self.rules)
            failed = moved is None
            after = before if failed else moved
            base = -1.0 if failed else -c.delta
        f1 = f2 = 0.0
        if not failed:
            if self._shaping_f1:
                f1 = (W.distance_error(before, ep.goal, ep.side_length)
                      - W.distance_error(after, ep.goal, ep.side_length))
            if self._shaping_f2:
                phi2 = self.demonstration_potential(before[ep.block], action)
                f2 = phi2 - self.phi2_prev
                self.phi2_prev = phi2
        self._advance_expert(action, failed, after)
        self.positions = after
        self.path.append(self._xyz())
        self.frames.append(self._render_state())
        truncated = not terminated and self.t >= c.horizon
        info = self._info()
        info.update(failed=failed, reward_terms={"base": base, "f1": f1, "f2": f2})
        if terminated or truncated:
            info["metrics"] = {"distance_error": W.distance_error(after, ep.goal, ep.side_length)}
            info["path"] = list(self.path)
        return self._obs(), float(base + f1 + f2), terminated, truncated, info

    def demonstration_potential(self, point: np.ndarray, action: int) -> float:
        """phi2: 1 when ``point`` is within a block length of the demonstration's closest point
        and ``action`` is what the demonstration does there (STOP at its last point)."""
        dist = np.linalg.norm(self.demo_points - point, axis=1)
        ix = int(np.argmin(dist))
        if dist[ix] < self.episode.side_length and action == self.demo_actions[ix]:
            return 1.0
        return -self.config.delta_f

    def _advance_expert(self, action: int, failed: bool, after: np.ndarray) -> None:
        """Keep the expert's plan while the agent follows it (or fails, changing nothing);
        re-plan from the new state, within the actions left, once the agent deviates."""
        if failed or action == STOP:
            return
        if self.plan and action == self.plan[0]:
            self.plan.pop(0)
            return
        ep = self.episode
        budget = max(self.config.horizon - self.t - 1, 0)
        self.plan = W.expert_plan(after, ep.goal, ep.block, self.rules, max_moves=budget) if budget else []

    # -- observation and info -----------------------------------------------------------------

    def _xyz(self) -> list[float]:
        x, z = self.positions[self.episode.block]
        return [float(x), self.episode.height, float(z)]

    def _render_state(self) -> np.ndarray:
        return self._renderer(self.episode.side_length).render(self.positions, self.episode.decoration)

    def _obs(self) -> dict[str, Any]:
        blocks = np.zeros((MAX_BLOCKS, 3), np.float32)
        n = self.positions.shape[0]
        blocks[:n, :2] = self.positions
        blocks[:n, 2] = 1.0
        return {"rgb": np.stack(self.frames), "blocks": blocks, "instruction": self.episode.instruction}

    def _info(self) -> dict[str, Any]:
        ep = self.episode
        return {
            "expert_action": int(self.plan[0]) if self.plan else STOP,
            "geodesic_distance": len(self.plan) * self.config.step_size,
            "distance_error": W.distance_error(self.positions, ep.goal, ep.side_length),
            "episode_id": ep.episode_id,
            "instruction_id": ep.instruction_id,
        }

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self.episode is not None:
            return self.frames[-1].copy()
        return None


class BlocksBenchmark:
    """The ``blocks`` benchmark: splits of the corpus and gymnasium envs over them."""

    name = "blocks"
    action_names = ACTION_NAMES
    table_metrics = ("distance_error", "distance_error_median")  # mean, median (vln.metrics.summarize)
    num_blocks = MAX_BLOCKS
    num_directions = W.NUM_DIRECTIONS

    def __init__(self, cfg: Any = None, *, data_dir: Path | None = None, seed: int = 0) -> None:
        self.config = as_config(cfg)
        self.data_dir = resolve_data_dir(self.config.data_dir, data_dir)
        self.train_split = self.config.train_split
        self.eval_splits = tuple(self.config.eval_splits)
        for split in (self.train_split, *self.eval_splits):
            if split not in SPLIT_FILES:
                raise UserError(f"unknown blocks split '{split}'; available: {', '.join(SPLIT_FILES)}")
        self.seed = seed
        self._episodes: dict[str, list[BlocksEpisode]] = {}

    def episodes(self, split: str) -> list[BlocksEpisode]:
        if split not in (self.train_split, *self.eval_splits):
            raise UserError(f"blocks benchmark has no split '{split}'; "
                            f"available: {', '.join((self.train_split, *self.eval_splits))}")
        if split not in self._episodes:
            episodes = load_split(self.data_dir, split, self.config.decoration)
            limit = self.config.max_episodes
            if limit is not None and limit < len(episodes):
                # a fixed subset (independent of the run seed) so quick runs compare with each other
                keep = np.sort(np.random.default_rng(0).permutation(len(episodes))[:limit])
                episodes = [episodes[i] for i in keep]
            self._episodes[split] = episodes
        return self._episodes[split]

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, seed: int = 0,
                 shuffle: bool = False) -> BlocksEnv:
        return BlocksEnv(split, config=self.config, episodes=self.episodes(split), rank=rank, world=world,
                         seed=seed, shuffle=shuffle)


if GYM_ID not in gymnasium.registry:
    gymnasium.register(id=GYM_ID, entry_point="vln.plugins.envs.blocks.env:BlocksEnv")
