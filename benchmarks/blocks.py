"""Blocks world speed: environment steps/s (render included), Misra-agent training frames/s, and how
long the paper's ~2.5 million frames (16 h on a GPU) would take here.

    python benchmarks/blocks.py [--steps 2000] [--updates 20] [--threads 1] [--epoch-episodes 240]

Rates are per second of this process's CPU time (``time.process_time``) and of wall time: on a
shared machine the first says what the code costs, the second what a run here actually gets.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from vln.checkpoints import CheckpointManager
from vln.interfaces import TrainContext
from vln.plugins.envs.blocks import BlocksConfig
from vln.plugins.envs.blocks.env import NUM_ACTIONS, BlocksBenchmark
from vln.plugins.policies import MisraConfig
from vln.plugins.policies.misra import factory
from vln.plugins.trainers import SupervisedConfig
from vln.plugins.trainers.supervised import Run, supervised_epoch

PAPER_FRAMES = 2_500_000
PAPER_HOURS = 16.0


class Clock:
    def __enter__(self) -> Clock:
        self.cpu, self.wall = time.process_time(), time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.cpu, self.wall = time.process_time() - self.cpu, time.perf_counter() - self.wall


def env_rates(benchmark: BlocksBenchmark, steps: int, policy: str) -> tuple[float, float]:
    """Steps per CPU second and per wall second; ``expert`` replays the demonstrations (the plan is
    kept), ``random`` deviates every step (the expert re-plans from each new state)."""
    env = benchmark.make_env("train", shuffle=True, seed=0)
    rng = np.random.default_rng(0)
    obs, info = env.reset()
    with Clock() as c:
        for _ in range(steps):
            action = info["expert_action"] if policy == "expert" else int(rng.integers(NUM_ACTIONS))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                obs, info = env.reset()
    return steps / c.cpu, steps / c.wall


def render_us(benchmark: BlocksBenchmark, repeats: int = 500) -> float:
    env = benchmark.make_env("train")
    env.reset()
    renderer = env._renderer(env.episode.side_length)
    with Clock() as c:
        for _ in range(repeats):
            renderer.render(env.positions, env.episode.decoration)
    return c.cpu / repeats * 1e6


def training_rates(benchmark: BlocksBenchmark, updates: int, batch: int) -> dict[str, float]:
    """Frames/s of acting (forward, no grad) and of a supervised update (forward + backward + Adam)."""
    torch.manual_seed(0)
    policy = factory(OmegaConf.structured(MisraConfig()), benchmark=benchmark)
    env = benchmark.make_env("train", shuffle=True, seed=0)
    frames, texts = [], []
    while len(frames) < batch:
        obs, info = env.reset()
        done = False
        while not done and len(frames) < batch:
            frames.append(obs["rgb"])
            texts.append(obs["instruction"])
            obs, _, terminated, truncated, info = env.step(info["expert_action"])
            done = terminated or truncated
    rgb = torch.from_numpy(np.stack(frames))
    prev = torch.zeros(batch, dtype=torch.long)
    not_done = torch.zeros(batch, dtype=torch.bool)
    target = torch.zeros(batch, dtype=torch.long)
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def act() -> None:
        with torch.no_grad():
            policy.step({"rgb": rgb}, policy.encode_instruction(texts), None, prev, not_done)

    def learn() -> None:
        out = policy.step({"rgb": rgb}, policy.encode_instruction(texts), None, prev, not_done)
        loss = torch.nn.functional.cross_entropy(out.logits, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    out = {}
    for name, fn in (("act", act), ("learn", learn)):
        fn()  # warm-up
        with Clock() as c:
            for _ in range(updates):
                fn()
        out[f"{name}_cpu"], out[f"{name}_wall"] = updates * batch / c.cpu, updates * batch / c.wall
    return out


class NullLogger:
    """The trainer logs every update; the benchmark keeps none of it."""

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None:
        pass


def supervised_epoch_rate(benchmark: BlocksBenchmark, episodes: int) -> tuple[float, float]:
    """Training frames per CPU and per wall second of the SUPERVISED trainer's own epoch loop
    (``supervised_epoch`` with the experiment's settings: demonstrations collected 48 at a time,
    mixed-step minibatches of 32), i.e. collection, rendering and A* included, as a run trains;
    the isolated update above leaves those out and encodes one instruction per frame."""
    torch.manual_seed(0)
    policy = factory(OmegaConf.structured(MisraConfig()), benchmark=benchmark)
    cfg = OmegaConf.structured(
        SupervisedConfig(episodes_per_epoch=episodes, collect_episodes=48, stop_weight=13.0)
    )
    with tempfile.TemporaryDirectory() as tmp:
        ctx = TrainContext(
            cfg=OmegaConf.create({"seed": 0}),
            benchmark=benchmark,
            policy=policy,
            aux_tasks={},
            logger=NullLogger(),
            run_dir=Path(tmp),
            checkpoints=CheckpointManager(tmp),
            seed=0,
        )
        run = Run(ctx, cfg, "supervised", float(cfg.lr))
        with Clock() as c:
            supervised_epoch(run, tag=0, episodes=episodes, description="benchmark epoch")
    # the frames trained on: the demonstrations (moves + STOP) of the episodes the epoch played,
    # which the envs of epoch tag 0 (seed 0) replay in the same order
    env = benchmark.make_env(benchmark.train_split, seed=0, shuffle=True)
    frames = 0
    for _ in range(episodes):
        env.reset()
        frames += len(env.demo_actions)
    return frames / c.cpu, frames / c.wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="environment steps per measurement")
    parser.add_argument("--updates", type=int, default=20, help="minibatches per training measurement")
    parser.add_argument("--batch", type=int, default=32, help="frames per minibatch (Misra: 32)")
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument(
        "--epoch-episodes",
        type=int,
        default=240,
        help="demonstrations of the trainer-loop measurement (0: skip it)",
    )
    parser.add_argument("--data-dir", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = BlocksConfig(data_dir=str(args.data_dir) if args.data_dir else "")
    benchmark = BlocksBenchmark(OmegaConf.structured(cfg))
    print(f"load average at start: {os.getloadavg()[0]:.1f}; torch threads {args.threads}")
    print(f"render 120x120 (one frame): {render_us(benchmark):.0f} us CPU")
    for policy in ("expert", "random"):
        cpu, wall = env_rates(benchmark, args.steps, policy)
        print(
            f"env steps/s, {policy:6s} actions (render + K=4 stack + expert): "
            f"{cpu:7.0f} CPU  {wall:7.0f} wall"
        )
    rates = training_rates(benchmark, args.updates, args.batch)
    print(f"acting forward, frames/s:         {rates['act_cpu']:7.1f} CPU  {rates['act_wall']:7.1f} wall")
    print(f"supervised update, frames/s:      {rates['learn_cpu']:7.1f} CPU  {rates['learn_wall']:7.1f} wall")
    # an RL frame is acted once (forward) and learned from once (forward + backward)
    rl_cpu = 1.0 / (1.0 / rates["act_cpu"] + 1.0 / rates["learn_cpu"])
    rl_wall = 1.0 / (1.0 / rates["act_wall"] + 1.0 / rates["learn_wall"])
    print(f"bandit frame (act + learn), /s:   {rl_cpu:7.1f} CPU  {rl_wall:7.1f} wall")
    if args.epoch_episodes:
        epoch_cpu, epoch_wall = supervised_epoch_rate(benchmark, args.epoch_episodes)
        print(
            f"supervised epoch loop ({args.epoch_episodes} demos), frames/s: "
            f"{epoch_cpu:7.1f} CPU  {epoch_wall:7.1f} wall"
        )
    for label, rate in (("supervised", rates["learn_cpu"]), ("bandit", rl_cpu)):
        hours = PAPER_FRAMES / rate / 3600
        print(
            f"{PAPER_FRAMES / 1e6:.1f}M frames, {label:10s}: {hours:6.1f} h of one core "
            f"({hours / PAPER_HOURS:.1f}x the paper's {PAPER_HOURS:.0f} h on a GPU)"
        )


if __name__ == "__main__":
    main()
