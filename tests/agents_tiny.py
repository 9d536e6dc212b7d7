"""A tiny benchmark and encoders for the agents tests: language decides the goal, images the way.

``TinyNav``: a 5x5 grid with a red and a blue cell; the instruction names one ("go to the red
square"). The agent turns 90° or moves one cell; STOP on the named cell is success. It sees the
grid egocentrically: a 9x9 image centred on itself (white) and rotated so it faces up, cells off
the grid grey. Only the instruction tells which coloured cell is the goal, so a policy must read
it, and the expert (shortest path, turning first) changes action often enough for the inflection
weights to matter. Fast enough for hundreds of episodes per test second.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from vln import hookimpl

ACTIONS = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")
SIZE = 5
VIEW = 2 * SIZE - 1
HEADINGS = ((0, -1), (1, 0), (0, 1), (-1, 0))  # up, right, down, left; TURN_RIGHT = +1


@dataclass
class TinyEpisode:
    episode_id: str
    instruction_id: str
    instruction: str
    start: tuple[int, int, int]
    goals: dict[str, tuple[int, int]]
    target: str


def make_episodes(n: int, seed: int, prefix: str) -> list[TinyEpisode]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        cells = rng.choice(SIZE * SIZE, size=3, replace=False)
        pos = [(int(c % SIZE), int(c // SIZE)) for c in cells]
        target = "red" if rng.random() < 0.5 else "blue"
        out.append(TinyEpisode(f"{prefix}{i}", str(1000 + i), f"go to the {target} square",
                               (*pos[0], int(rng.integers(4))), {"red": pos[1], "blue": pos[2]}, target))
    return out


class TinyNavEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, episodes: list[TinyEpisode], seed: int = 0, shuffle: bool = False,
                 max_steps: int = 30, split: list[TinyEpisode] | None = None) -> None:
        self.episodes, self.shuffle, self.max_steps = episodes, shuffle, max_steps
        self.split = split or episodes  # what reset(options={"episode_index": i}) indexes
        self.steps_taken = 0  # over every episode: what a paused sub-env does not add to
        self.rng = np.random.default_rng(seed)
        self.order = self.rng.permutation(len(episodes)) if shuffle else np.arange(len(episodes))
        self.cursor = 0
        self.observation_space = gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (VIEW, VIEW, 3), np.uint8),
            "depth": gym.spaces.Box(0.0, 1.0, (VIEW, VIEW, 1), np.float32),
            "blocked": gym.spaces.Discrete(2),
            "instruction": gym.spaces.Text(64, charset="abcdefghijklmnopqrstuvwxyz "),
        })
        self.action_space = gym.spaces.Discrete(len(ACTIONS))

    def _goal(self) -> tuple[int, int]:
        return self.ep.goals[self.ep.target]

    def _view(self, x: int, y: int) -> tuple[int, int]:
        """World cell -> pixel of the egocentric view (agent at the centre, facing up)."""
        dx, dy = x - self.x, y - self.y
        for _ in range(self.h):
            dx, dy = dy, -dx  # maps the heading's direction onto "up"
        return SIZE - 1 + dx, SIZE - 1 + dy

    def _obs(self) -> dict[str, Any]:
        rgb = np.full((VIEW, VIEW, 3), 128, np.uint8)
        depth = np.ones((VIEW, VIEW, 1), np.float32)
        for x in range(SIZE):
            for y in range(SIZE):
                u, v = self._view(x, y)
                rgb[v, u] = 0
                depth[v, u] = 0.5
        for colour, value in (("red", (255, 0, 0)), ("blue", (0, 0, 255))):
            u, v = self._view(*self.ep.goals[colour])
            rgb[v, u] = value
        rgb[SIZE - 1, SIZE - 1] = np.maximum(rgb[SIZE - 1, SIZE - 1], 200)
        return {"rgb": rgb, "depth": depth, "blocked": np.int64(self.blocked),
                "instruction": self.ep.instruction}

    def expert(self) -> int:
        """Forward while the goal is ahead, else turn towards its side: what the view shows."""
        u, v = self._view(*self._goal())
        du, dv = u - (SIZE - 1), v - (SIZE - 1)
        if (du, dv) == (0, 0):
            return 0
        if dv < 0:
            return 1
        return 2 if du < 0 else 3

    def _distance(self) -> float:
        gx, gy = self._goal()
        return float(abs(gx - self.x) + abs(gy - self.y))

    def _info(self) -> dict[str, Any]:
        return {"expert_action": self.expert(), "geodesic_distance": self._distance(),
                "episode_id": self.ep.episode_id, "instruction_id": self.ep.instruction_id}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "episode_index" in options:
            self.ep = self.split[int(options["episode_index"])]
        else:
            self.ep = self.episodes[int(self.order[self.cursor % len(self.episodes)])]
            self.cursor += 1
            if self.shuffle and self.cursor % len(self.episodes) == 0:
                self.order = self.rng.permutation(len(self.episodes))
        self.x, self.y, self.h = self.ep.start
        self.steps = 0
        self.blocked = False  # a forward step into the border, as the simulator's bump sensor says
        self.path = [[float(self.x), 0.0, float(self.y)]]
        return self._obs(), self._info()

    def step(self, action: int):
        action = int(action)
        self.steps += 1
        self.steps_taken += 1
        before = (self.x, self.y)
        if action == 1:
            dx, dy = HEADINGS[self.h]
            self.x = min(max(self.x + dx, 0), SIZE - 1)
            self.y = min(max(self.y + dy, 0), SIZE - 1)
        elif action == 2:
            self.h = (self.h - 1) % 4
        elif action == 3:
            self.h = (self.h + 1) % 4
        self.blocked = action == 1 and (self.x, self.y) == before
        self.path.append([float(self.x), 0.0, float(self.y)])
        terminated = action == 0
        truncated = not terminated and self.steps >= self.max_steps
        info = self._info()
        reward = 0.0
        if terminated or truncated:
            success = float(terminated and self._distance() == 0.0)
            reward = success
            info["metrics"] = {"sr": success, "ne": self._distance(), "pl": float(len(self.path) - 1)}
            info["path"] = self.path
        return self._obs(), reward, terminated, truncated, info


class TinyNav:
    name = "tinynav"
    action_names = ACTIONS
    train_split = "train"
    eval_splits = ("val",)
    table_metrics = ("sr", "ne", "pl")
    plays_episode_index = True

    def __init__(self, train: int = 64, val: int = 12, seed: int = 0, max_steps: int = 30) -> None:
        self.max_steps = max_steps
        self._episodes = {"train": make_episodes(train, seed, "t"), "val": make_episodes(val, seed + 1, "v")}

    def episodes(self, split: str) -> list[TinyEpisode]:
        return self._episodes[split]

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, seed: int = 0,
                 shuffle: bool = False) -> TinyNavEnv:
        return TinyNavEnv(self._episodes[split][rank::world], seed=seed, shuffle=shuffle,
                          max_steps=self.max_steps, split=self._episodes[split])


class TinyWords(nn.Module):
    """Word embeddings, one row per token: the shape of the lstm encoder's output."""

    def __init__(self, size: int = 8) -> None:
        super().__init__()
        self.words = {w: i + 1 for i, w in enumerate("go to the red blue square".split())}
        self.embedding = nn.Embedding(len(self.words) + 2, size, padding_idx=0)
        self.output_size = size

    def forward(self, texts):
        ids = [[self.words.get(w, len(self.words) + 1) for w in t.split()] for t in texts]
        L = max(1, max(len(x) for x in ids))
        tokens = torch.zeros(len(ids), L, dtype=torch.long)
        for r, x in enumerate(ids):
            tokens[r, : len(x)] = torch.tensor(x, dtype=torch.long)
        return self.embedding(tokens), tokens > 0


class TinyVision(nn.Module):
    """Per-cell features (B, 81, D) and a pooled vector, for rgb and depth.

    ``frozen="all"``: no weight trains (cached whole); ``frozen="backbone"``: the per-cell layers
    are frozen under a trainable head and the encoder offers the backbone-cache protocol.
    """

    def __init__(self, size: int = 8, frozen: str = "") -> None:
        super().__init__()
        self.rgb = nn.Linear(3 + 2, size)
        self.depth = nn.Linear(1, size)
        self.head = nn.Linear(size, size)
        self.output_sizes = {"rgb": size, "depth": size}
        ys, xs = torch.meshgrid(torch.arange(VIEW), torch.arange(VIEW), indexing="ij")
        coords = torch.stack([xs, ys], -1).reshape(1, VIEW * VIEW, 2).float() / (SIZE - 1) - 1.0
        self.register_buffer("coords", coords)
        self.frozen_backbone = frozen == "backbone"
        frozen_modules = {"all": [self], "backbone": [self.rgb, self.depth]}.get(frozen, [])
        for module in frozen_modules:
            for p in module.parameters():
                p.requires_grad_(False)

    def frozen_features(self, obs):
        rgb = obs["rgb"].float().reshape(obs["rgb"].shape[0], VIEW * VIEW, 3) / 255.0
        cells = torch.relu(self.rgb(torch.cat([rgb, self.coords.expand(rgb.shape[0], -1, -1)], -1)))
        depth = torch.relu(self.depth(obs["depth"].reshape(obs["depth"].shape[0], VIEW * VIEW, 1)))
        return {"rgb": cells, "depth": depth}

    def from_frozen_features(self, features):
        cells = torch.relu(self.head(features["rgb"]))
        depth = features["depth"]
        return {"rgb": (cells, cells.mean(1) + cells.amax(1)), "depth": (depth, depth.mean(1))}

    def forward(self, obs):
        return self.from_frozen_features(self.frozen_features(obs))


@dataclass
class TinyNavConfig:
    train: int = 64
    val: int = 12
    max_steps: int = 30


@dataclass
class TinyWordsConfig:
    size: int = 8


@dataclass
class TinyVisionConfig:
    size: int = 8
    frozen: str = ""


# This module is a plugin: ``plugin_manager.register_plugin(agents_tiny, "agents_tiny")``.


@hookimpl
def register_envs(register):
    register("tinynav", lambda cfg, *, seed, **_: TinyNav(cfg.train, cfg.val, seed, cfg.max_steps),
             TinyNavConfig)


@hookimpl
def register_instruction_encoders(register):
    register("tinywords", lambda cfg, **_: TinyWords(cfg.size), TinyWordsConfig)


@hookimpl
def register_visual_encoders(register):
    register("tinyvision", lambda cfg, **_: TinyVision(cfg.size, cfg.frozen), TinyVisionConfig)


class ListLogger:
    """Keeps every logged metric in memory (what the trainers tests inspect)."""

    def __init__(self) -> None:
        self.records: list[tuple[int, dict[str, float]]] = []

    def log_config(self, config: dict[str, Any]) -> None:
        pass

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None:
        self.records.append((step, dict(metrics)))

    def log_artifact(self, path: Any, name: str | None = None) -> None:
        pass

    def finish(self) -> None:
        pass

    def series(self, key: str) -> list[float]:
        return [m[key] for _, m in self.records if key in m]


def build_policy(kind: str = "cma", *, vision: str = "", aux: dict | None = None, fusion: str = "attention",
                 seed: int = 0, **overrides: Any) -> nn.Module:
    """A tiny CMA or Seq2Seq on the tiny encoders, built the way the policy factory builds it."""
    from omegaconf import OmegaConf

    from vln.plugins.policies import CMAConfig, Seq2SeqConfig
    from vln.plugins.policies.cma import factory as cma_factory
    from vln.plugins.policies.seq2seq import factory as seq2seq_factory

    torch.manual_seed(seed)
    sizes = {"hidden_size": 32, "instruction_hidden_size": 16, "visual_size": 16, "visual_dropout": 0.0,
             **overrides}
    config, factory = {"cma": (CMAConfig, cma_factory), "seq2seq": (Seq2SeqConfig, seq2seq_factory)}[kind]
    cfg = OmegaConf.structured(config(**sizes))
    aux_cfg = OmegaConf.create({"tasks": aux or {}, "fusion": fusion})
    return factory(cfg, benchmark=TinyNav(), instruction_encoder=TinyWords(),
                   visual_encoder=TinyVision(frozen=vision), aux_cfg=aux_cfg)


def make_ctx(run_dir: Any, policy: nn.Module, benchmark: Any, *, seed: int = 0, resume: bool = False,
             aux_tasks: dict | None = None, logger: Any = None) -> Any:
    from omegaconf import OmegaConf

    from vln.checkpoints import CheckpointManager
    from vln.interfaces import TrainContext

    cfg = OmegaConf.create({"resume": resume, "seed": seed})
    return TrainContext(cfg=cfg, benchmark=benchmark, policy=policy, aux_tasks=aux_tasks or {},
                        logger=logger or ListLogger(), run_dir=run_dir,
                        checkpoints=CheckpointManager(run_dir), seed=seed)


def one_thread():
    """Generator for an autouse fixture: tiny models run 10-40x faster on one thread on a shared
    2-core machine (intra-op threads spin while other processes hold the cores)."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
