"""Environment steps per second with 1, 2 and 4 async sub-environments (gymnasium AsyncVectorEnv).

Each sub-environment is its own process running the ``rooms`` simulator (the default benchmark:
render RGB + depth, move, compute the expert's next action); the policy side here is free (random
moves), so the figure is the environment's own throughput, the ceiling a trainer's collection can
reach. One in-process (sync) env is the baseline the async ones are compared with.

    python benchmarks/envs_parallel.py [--envs 1 2 4] [--seconds 20] [--resolution 64]

A tiny rooms dataset (2 training houses) is generated on first use in ``--data-dir``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np


def build_benchmark(data_dir: Path, resolution: int) -> Any:
    from hydra import compose, initialize_config_module

    from vln import plugin_manager

    registry = plugin_manager.load()
    overrides = ["env=rooms", "env.train_houses=2", "env.val_unseen_houses=1", "env.test_houses=1",
                 "env.train_episodes=24", "env.val_seen_episodes=4", "env.val_unseen_episodes=4",
                 "env.test_episodes=4", "env.workers=1", f"env.resolution={resolution}"]
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    return registry.get("envs", "rooms").build(cfg.env, seed=0, data_dir=data_dir)


def steps_per_second(benchmark: Any, num_envs: int, asynchronous: bool, seconds: float, warmup: int) -> float:
    """Env steps (summed over sub-environments) per wall-clock second, after ``warmup`` steps."""
    from vln.rollout import make_vector_env

    envs = make_vector_env(benchmark, benchmark.train_split, num_envs, seed=0, shuffle=True,
                           asynchronous=asynchronous)
    rng = np.random.default_rng(0)
    try:
        envs.reset(seed=0)
        for _ in range(warmup):
            envs.step(rng.integers(1, 4, size=num_envs))  # move/turn; never STOP, episodes run long
        done, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            envs.step(rng.integers(1, 4, size=num_envs))
            done += num_envs
        return done / (time.perf_counter() - start)
    finally:
        envs.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--seconds", type=float, default=20.0, help="measured time per setting")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument("--data-dir", type=Path, default=Path("~/.cache/vln/bench-data").expanduser())
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per env process, not a thread pool each

    benchmark = build_benchmark(args.data_dir, args.resolution)
    print(f"# {platform.machine()}, {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start; "
          f"rooms {args.resolution}x{args.resolution} RGB+depth, {args.seconds:.0f} s per setting")
    baseline = steps_per_second(benchmark, 1, False, args.seconds, args.warmup)
    rows = [("1 sync (in-process)", baseline)]
    for n in args.envs:
        rows.append((f"{n} async", steps_per_second(benchmark, n, True, args.seconds, args.warmup)))
    print("| envs | steps/s | vs 1 sync |")
    print("|---|---:|---:|")
    for name, value in rows:
        print(f"| {name} | {value:.1f} | {value / baseline:.2f}x |")
    print(f"# load average {os.getloadavg()[0]:.1f} at end")


if __name__ == "__main__":
    main()
