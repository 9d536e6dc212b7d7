"""DAgger collection throughput: frames/s of an acting round, by how the environments are stepped.

    python benchmarks/collect.py [--episodes 40] [--beta 0.0625] [--checkpoint RUN_DIR/checkpoints/final]
                                 [--variants 'name=override ...' ...] [overrides...]

In a DAgger round past the first the policy acts at almost every step (β = 0.5^i), and with a
frozen pretrained encoder (``visual=efficientnet``) its backbone runs on every frame. Each variant
runs in its own process: a first round of ``--episodes`` episodes warms it up (the scenes a run has
loaded by then, as a run's later rounds find them), then a second round of as many is timed, as
``collect_dataset`` plays it: policy steps, environment steps and the stored features. Frames are
the steps of the collected episodes; the ratio is against the first variant. ``--checkpoint`` gives
a trained policy, which walks like the one of a late round (an untrained one stops early or
wanders to the step limit). Overrides after the options apply to every variant (Hydra syntax, e.g.
``visual=efficientnet env.train_houses=100``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

DEFAULT_VARIANTS = [
    "1 env=trainer.num_envs=1",
    "8 envs, 8 processes=trainer.num_envs=8 trainer.async_envs=true",
    "8 envs, this process=trainer.num_envs=8 trainer.async_envs=false",
]


def worker(args: argparse.Namespace) -> None:
    import torch
    from train import build, compose

    from vln.checkpoints import CheckpointManager, load_checkpoint, load_weights
    from vln.experiment import MultiLogger
    from vln.interfaces import TrainContext
    from vln.plugins.trainers.imitation import collect_dataset

    torch.set_num_threads(1)
    cfg = compose(args.overrides)
    benchmark, policy = build(cfg)
    if args.checkpoint:
        load_weights(policy, load_checkpoint(args.checkpoint)["policy"], args.checkpoint)
    with tempfile.TemporaryDirectory() as run_dir:
        ctx = TrainContext(cfg=cfg, benchmark=benchmark, policy=policy, aux_tasks={}, logger=MultiLogger([]),
                           run_dir=Path(run_dir), checkpoints=CheckpointManager(run_dir), seed=0)

        def round_(iteration: int) -> tuple[float, int]:
            start = time.perf_counter()
            episodes = collect_dataset(ctx, cfg.trainer, iteration=iteration, beta=args.beta,
                                       num_episodes=args.episodes, description="collect", save=lambda: None)
            return time.perf_counter() - start, int(sum(episodes.lengths))

        round_(1)
        seconds, frames = round_(2)
    print(json.dumps({"seconds": seconds, "frames": frames, "frames_per_s": frames / seconds}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=40, help="per round (one warm-up, one timed)")
    parser.add_argument("--beta", type=float, default=0.0625, help="the expert's share (round 5: 0.5^4)")
    parser.add_argument("--checkpoint", default="", help="policy weights (a checkpoint dir)")
    parser.add_argument("--variants", nargs="+", default=DEFAULT_VARIANTS,
                        help="'name=overrides', space-separated overrides after the first '='")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every variant")
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    print(f"# {platform.machine()}, Python {platform.python_version()}, one torch thread; "
          f"beta {args.beta}, {args.episodes} episodes timed after as many to warm up; "
          f"overrides: {' '.join(args.overrides) or '(none)'}; load {os.getloadavg()[0]:.1f}")
    print("| variant | frames | s | frames/s | ratio |\n|---|---:|---:|---:|---:|")
    base = None
    for variant in args.variants:
        name, _, extra = variant.partition("=")
        command = [sys.executable, __file__, "--worker", "--episodes", str(args.episodes), "--beta",
                   str(args.beta), *(["--checkpoint", args.checkpoint] if args.checkpoint else []),
                   "--", *args.overrides, *extra.split()]
        out = subprocess.run(command, capture_output=True, text=True, env=env)
        if out.returncode:
            sys.exit(f"variant {name!r} failed:\n{out.stderr.strip().splitlines()[-1]}")
        row = json.loads(out.stdout.strip().splitlines()[-1])
        base = base or row["frames_per_s"]
        print(f"| {name} | {row['frames']} | {row['seconds']:.1f} | {row['frames_per_s']:.1f} | "
              f"{row['frames_per_s'] / base:.2f}x |", flush=True)


if __name__ == "__main__":
    main()
