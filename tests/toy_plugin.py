"""A tiny plugin the core tests register: a corridor benchmark, a linear policy, a one-loop trainer.

It exercises the core (registry, config store, experiment, run dir, table, sweeps) without the
heavy built-ins, in well under a second per run. Not part of the product.
"""

from __future__ import annotations

import os
import signal
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from vln import hookimpl
from vln.interfaces import PolicyOutput

ACTIONS = ("STOP", "LEFT", "RIGHT")


@dataclass
class CorridorConfig:
    length: int = 6
    episodes: int = 8
    fail: bool = False
    signal_at_val_episode: int = 0  # the val env sends SIGTERM to its process as it starts this one


@dataclass
class CorridorEpisode:
    episode_id: str
    instruction_id: str
    instruction: str
    start: int
    goal: int


class CorridorEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, episodes: list[CorridorEpisode], length: int, signal_at: int = 0) -> None:
        self.episodes, self.length, self.cursor, self.signal_at = episodes, length, 0, signal_at
        self.observation_space = gym.spaces.Dict({
            "rgb": gym.spaces.Box(0, 255, (1, length, 3), np.uint8),
            "depth": gym.spaces.Box(0.0, 1.0, (1, length, 1), np.float32),
            "instruction": gym.spaces.Text(64),
        })
        self.action_space = gym.spaces.Discrete(len(ACTIONS))

    def _obs(self) -> dict[str, Any]:
        rgb = np.zeros((1, self.length, 3), np.uint8)
        rgb[0, self.pos] = 255
        return {"rgb": rgb, "depth": np.zeros((1, self.length, 1), np.float32),
                "instruction": self.episode.instruction}

    def _info(self) -> dict[str, Any]:
        expert = 0 if self.pos == self.episode.goal else (1 if self.pos > self.episode.goal else 2)
        return {"expert_action": expert, "geodesic_distance": float(abs(self.pos - self.episode.goal)),
                "episode_id": self.episode.episode_id, "instruction_id": self.episode.instruction_id}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        index = (options or {}).get("episode_index", self.cursor)
        self.episode = self.episodes[index % len(self.episodes)]
        self.cursor = index + 1
        self.pos, self.steps, self.path = self.episode.start, 0, [self.episode.start]
        if self.cursor == self.signal_at:
            os.kill(os.getpid(), signal.SIGTERM)
        return self._obs(), self._info()

    def get_state(self) -> dict[str, Any]:
        """Where the env is mid-episode: what a trainer checkpoints to resume exactly."""
        return {"cursor": self.cursor, "pos": self.pos, "steps": self.steps, "path": list(self.path)}

    def set_state(self, state: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
        self.episode = self.episodes[(int(state["cursor"]) - 1) % len(self.episodes)]
        self.cursor, self.pos, self.steps = int(state["cursor"]), int(state["pos"]), int(state["steps"])
        self.path = [int(p) for p in state["path"]]
        return self._obs(), self._info()

    def step(self, action: int):
        self.steps += 1
        if action == 1:
            self.pos = max(0, self.pos - 1)
        elif action == 2:
            self.pos = min(self.length - 1, self.pos + 1)
        self.path.append(self.pos)
        terminated, truncated = action == 0, self.steps >= 2 * self.length
        info = self._info()
        if terminated or truncated:
            success = float(terminated and self.pos == self.episode.goal)
            info["metrics"] = {"sr": success, "ne": float(abs(self.pos - self.episode.goal)),
                               "pl": float(len(self.path) - 1)}
            info["path"] = [[float(p), 0.0, 0.0] for p in self.path]
        return self._obs(), float(terminated and self.pos == self.episode.goal), terminated, truncated, info


class CorridorBenchmark:
    name = "corridor"
    action_names = ACTIONS
    train_split = "train"
    eval_splits = ("val",)
    table_metrics = ("sr", "ne", "pl")

    def __init__(self, cfg: Any, seed: int) -> None:
        if cfg.fail:
            from vln.errors import UserError

            raise UserError("corridor: asked to fail")
        rng = np.random.default_rng(seed)
        self.length, self.signal_at_val_episode = cfg.length, cfg.get("signal_at_val_episode", 0)
        self._episodes = {}
        for split in ("train", "val"):
            eps = []
            for i in range(cfg.episodes):
                start, goal = rng.integers(0, cfg.length, size=2)
                eps.append(CorridorEpisode(f"{split}{i}", f"{split}{i}", f"go to cell {goal}", int(start),
                                           int(goal)))
            self._episodes[split] = eps

    def episodes(self, split: str) -> list[CorridorEpisode]:
        return self._episodes[split]

    def make_env(self, split: str, *, rank: int = 0, world: int = 1, seed: int = 0,
                 shuffle: bool = False) -> CorridorEnv:
        return CorridorEnv(self._episodes[split][rank::world], self.length,
                           self.signal_at_val_episode if split == "val" else 0)


@dataclass
class LinearConfig:
    hidden: int = 8


def _linear_policy(cfg: Any, *, benchmark: Any, **_: Any) -> Any:
    import torch
    from torch import nn

    class Linear(nn.Module):
        """Reads its position from rgb and the goal digit from the text: enough to solve it."""

        def __init__(self) -> None:
            super().__init__()
            self.num_actions, self.belief_size, self.visual_size = len(ACTIONS), cfg.hidden, cfg.hidden
            self.visual = nn.Linear(benchmark.length, cfg.hidden)
            self.goal = nn.Embedding(10, cfg.hidden)
            self.head = nn.Linear(2 * cfg.hidden, len(ACTIONS))

        def encode_instruction(self, texts):
            ids = torch.tensor([int(t.split()[-1]) for t in texts])
            return self.goal(ids), torch.ones(len(texts), 1, dtype=torch.bool)

        def initial_state(self, batch_size):
            return torch.zeros(batch_size, 1)

        def _forward(self, obs, instruction):
            v = self.visual(obs["rgb"][..., 0, :, 0].float() / 255.0)
            goal = instruction[0].expand(*v.shape[:-1], -1) if v.dim() == 2 else instruction[0].expand_as(v)
            return self.head(torch.cat([v, goal], -1)), v

        def step(self, obs, instruction, state, prev_action, not_done):
            logits, v = self._forward(obs, instruction)
            return PolicyOutput(logits, state, v, v, {})

        def sequence(self, obs, instruction, prev_action, not_done):
            logits, v = self._forward(obs, instruction)
            return PolicyOutput(logits, None, v, v, {})

    return Linear()


@dataclass
class OneLoopConfig:
    updates: int = 60
    lr: float = 0.05
    checkpoint_every: int = 0  # updates between checkpoints; 0 = only at the end
    sleep_s: float = 0.0  # per update, so that a test can kill the run half way
    signal_at: int = 0  # rank 0 sends itself `signal` after this update (0 = never): preemption tests
    signal: str = "SIGTERM"


class OneLoopTrainer:
    """Behaviour cloning on expert labels, one step per update, following the platform's
    conventions: DDP through ``vln.distributed.wrap``, periodic checkpoints, exact resume, and a
    preemption check after every update."""

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg

    def fit(self, ctx: Any) -> None:
        import time

        import torch

        from vln import distributed, preemption

        policy = ctx.policy
        model = distributed.wrap(policy)
        optimizer = torch.optim.Adam(policy.parameters(), lr=self.cfg.lr)
        env = ctx.benchmark.make_env(ctx.benchmark.train_split)  # this rank's shard

        def save(step: int) -> Any:
            envs = distributed.gather_objects(env.get_state())  # collective: each rank's position
            return ctx.checkpoints.save(step, {"policy": policy.state_dict(),
                                               "optimizer": optimizer.state_dict(), "envs": envs})

        start, latest = 0, ctx.checkpoints.latest() if ctx.cfg.get("resume") else None
        if latest is None:
            obs, info = env.reset()
        else:
            state = ctx.checkpoints.load(latest)
            policy.load_state_dict(state["policy"])
            optimizer.load_state_dict(state["optimizer"])
            obs, info = env.set_state(state["envs"][distributed.rank()])
            start = int(state["step"])
        for update in range(start, self.cfg.updates):
            instruction = model.encode_instruction([obs["instruction"]])
            tensor_obs = {"rgb": torch.as_tensor(obs["rgb"])[None]}
            out = model.step(tensor_obs, instruction, policy.initial_state(1), None, None)
            loss = torch.nn.functional.cross_entropy(out.logits, torch.tensor([info["expert_action"]]))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            ctx.logger.log_metrics(update, {"loss/task": float(loss.detach())})
            obs, _, terminated, truncated, info = env.step(info["expert_action"])
            if terminated or truncated:
                obs, info = env.reset()
            time.sleep(self.cfg.sleep_s)
            if self.cfg.checkpoint_every and (update + 1) % self.cfg.checkpoint_every == 0:
                save(update + 1)
            if update + 1 == self.cfg.signal_at and distributed.is_main():
                os.kill(os.getpid(), getattr(signal, self.cfg.signal))
            preemption.check(lambda step=update + 1: save(step))
        save(self.cfg.updates)


@hookimpl
def register_envs(register):
    register("corridor", lambda cfg, *, seed, **_: CorridorBenchmark(cfg, seed), CorridorConfig)


@hookimpl
def register_policies(register):
    register("linear", _linear_policy, LinearConfig)


@hookimpl
def register_trainers(register):
    register("oneloop", lambda cfg, **_: OneLoopTrainer(cfg), OneLoopConfig)
