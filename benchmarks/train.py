"""Training throughput and memory of the default agent (CMA on env=rooms, lstm + cnn encoders).

    python benchmarks/train.py [--batches 1 8 16] [--updates 6] [--collect 60] [--eval-episodes 20]
                               [--busy-threads 1 2] [--profile] [--checkpoint RUN_DIR/checkpoints/final]
                               [overrides...]

Figures: training frames/s (the trainers' own update, ``imitation.Learner.update``: sequence-mode
forward over a batch of whole expert episodes, inflection-weighted loss, backward, Adam step;
frames = real steps, padding excluded) and the peak RSS of a process that trains at each batch
size; then evaluation episodes/s and steps/s (greedy decoding, every metric) with 1 and 2
environment processes and with 8 environments in this process (the default), and the last again
with the env's shortest-path expert computed at every step, as before evaluation skipped it, for the policy of
``--checkpoint`` (a trained agent stops where it thinks the goal is; an untrained one wanders to
the 500-step limit, so without a checkpoint only steps/s is meaningful). Each batch size runs in
its own process so its peak RSS is its own. The components are the composed default config of
``vln run`` (Hydra overrides after the options apply, e.g. ``env.resolution=128``). The thesis
trained at batch 1 because that is what fit its 8 GB GPU; the table shows how far a CPU machine's
RAM goes.

``--profile`` splits one batch-5 update's self CPU time (torch.profiler) into convolutions, matrix
products and the rest: where a faster update would have to come from.

``--busy-threads`` repeats the batch-5 training figure with 1 and 2 torch threads while another
process spins on one core (a shared machine): why the default ``num_threads`` is 1.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any


def compose(overrides: list[str]) -> Any:
    from hydra import compose as hydra_compose
    from hydra import initialize_config_module

    from vln import plugin_manager

    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def build_benchmark(cfg: Any) -> Any:
    """The benchmark of a composed config, as ``vln run`` builds it (generated on first use)."""
    from vln import plugin_manager

    registry = plugin_manager.load()
    return registry.get("envs", cfg.env.name).build(cfg.env, seed=int(cfg.seed),
                                                    data_dir=Path(str(cfg.data_dir)).expanduser(),
                                                    cache_dir=Path(str(cfg.cache_dir)).expanduser())


def build(cfg: Any) -> tuple[Any, Any]:
    from omegaconf import OmegaConf

    from vln import plugin_manager

    registry = plugin_manager.load()
    benchmark = build_benchmark(cfg)
    encoder = registry.get("instruction_encoders", cfg.encoder.name).build(
        cfg.encoder, benchmark=benchmark, cache_dir=Path(str(cfg.cache_dir)).expanduser())
    visual = registry.get("visual_encoders", cfg.visual.name).build(cfg.visual, benchmark=benchmark)
    policy = registry.get("policies", cfg.policy.name).build(
        cfg.policy, benchmark=benchmark, instruction_encoder=encoder, visual_encoder=visual,
        aux_cfg=OmegaConf.create({"tasks": {}, "fusion": cfg.aux_fusion}))
    return benchmark, policy


def checkpoint_args(doc: str) -> argparse.Namespace:
    """``CHECKPOINT [--split] [--episodes] [override ...]``: the arguments of the scripts that score
    a trained policy on expert episodes (``parting_choice.py``, ``room_head.py``)."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint")
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("overrides", nargs="*")
    return parser.parse_intermixed_args()


def trained(args: argparse.Namespace) -> tuple[Any, Any]:
    """The benchmark and the policy of ``args.overrides``, with the weights of ``args.checkpoint``,
    in eval mode on one thread."""
    import torch

    from vln.checkpoints import load_checkpoint

    torch.set_num_threads(1)
    benchmark, policy = build(compose(args.overrides))
    policy.load_state_dict(load_checkpoint(args.checkpoint)["policy"])
    return benchmark, policy.eval()


def teacher_forced(policy: Any, obs: dict[str, Any], expert: Any, text: str) -> Any:
    """The policy's output at every step of one expert episode (``obs`` (T, 1, ...), ``expert``
    (T,) its actions), teacher-forced along it, reading ``text``."""
    import torch

    prev = torch.zeros(len(expert), 1, dtype=torch.long)
    prev[1:, 0] = expert[:-1]
    not_done = torch.ones(len(expert), 1, dtype=torch.bool)
    not_done[0] = False
    return policy.sequence(obs, policy.encode_instruction([text]), prev, not_done)


def worker(args: argparse.Namespace) -> None:
    """One batch size in this process: the trainer's updates over stored episodes, then peak RSS."""
    import torch

    from vln.checkpoints import CheckpointManager
    from vln.experiment import MultiLogger
    from vln.interfaces import TrainContext
    from vln.plugins.trainers.imitation import Learner
    from vln.rollout import EpisodeFile, Rollout

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = compose(args.overrides)
    benchmark, policy = build(cfg)
    episodes = EpisodeFile(args.data)
    with tempfile.TemporaryDirectory() as run_dir:
        ctx = TrainContext(cfg=cfg, benchmark=benchmark, policy=policy, aux_tasks={}, logger=MultiLogger([]),
                           run_dir=Path(run_dir), checkpoints=CheckpointManager(run_dir), seed=0)
        learner = Learner(ctx, cfg.trainer, "benchmark", args.updates + 2)

        def batch(u: int) -> Rollout:
            return Rollout.cat([episodes[(u * args.batch + i) % len(episodes)] for i in range(args.batch)])

        learner.update(batch(0))  # warm-up: allocator, lazy imports
        seconds, frames = 0.0, 0
        for u in range(1, args.updates + 1):
            b = batch(u)
            start = time.perf_counter()
            learner.update(b)
            seconds += time.perf_counter() - start
            frames += int(b.valid.sum())
        shares = _profile(learner, batch(args.updates + 1)) if args.profile else {}
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"batch": args.batch, "frames_per_s": frames / seconds, "frames": frames,
                      "seconds": seconds, "peak_rss_mb": rss_mb,
                      "mean_steps": frames / (args.updates * args.batch), "profile": shares}))


PROFILE_GROUPS = {"convolutions (forward + backward)": ("convolution",),
                  "matrix products (GRUs, linear layers)": ("aten::mm", "aten::addmm", "aten::bmm")}


def _profile(learner: Any, batch: Any) -> dict[str, float]:
    """Shares of one update's self CPU time by kind of op (torch.profiler)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        learner.update(batch)
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    shares = {group: sum(e.self_cpu_time_total for e in events if any(k in e.key for k in keys)) / total
              for group, keys in PROFILE_GROUPS.items()}
    shares["everything else (small autograd and tensor ops)"] = 1.0 - sum(shares.values())
    return shares


def _spin() -> None:
    while True:
        pass


def _train_row(args: argparse.Namespace, data: Path, batch: int, threads: int,
               profile: bool = False) -> dict[str, Any]:
    command = [sys.executable, __file__, "--worker", "--batch", str(batch), "--data", str(data),
               "--updates", str(args.updates), "--threads", str(threads), *(["--profile"] * profile),
               *args.overrides]
    out = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 8, 16])
    parser.add_argument("--updates", type=int, default=6)
    parser.add_argument("--eval-episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    parser.add_argument("--busy-threads", type=int, nargs="*", default=[],
                        help="thread counts to time at batch 5 beside a process spinning on one core")
    parser.add_argument("--collect", type=int, default=0,
                        help="episodes of the expert collection figure (default: the largest batch)")
    parser.add_argument("--checkpoint", default="", help="policy weights for the evaluation figures")
    parser.add_argument("--profile", action="store_true",
                        help="where one batch-5 update's CPU time goes, by kind of op")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--batch", type=int, default=1, help=argparse.SUPPRESS)
    parser.add_argument("--data", default="", help=argparse.SUPPRESS)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the default config")
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return

    import torch

    from vln.evaluation import evaluate
    from vln.rollout import collect, make_vector_env, save_episodes

    torch.set_num_threads(args.threads)
    cfg = compose(args.overrides)
    benchmark, policy = build(cfg)
    print(f"# {platform.machine()} {os.cpu_count()} cores, torch {torch.__version__}, "
          f"threads {args.threads}, load average {os.getloadavg()[0]:.1f}; env={cfg.env.name} "
          f"encoder={cfg.encoder.name} visual={cfg.visual.name} policy={cfg.policy.name}; "
          f"{sum(p.numel() for p in policy.parameters()):,} parameters")
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "episodes.safetensors"
        envs = make_vector_env(benchmark, benchmark.train_split, 1, seed=0, shuffle=True)
        try:
            start = time.perf_counter()
            rollout = collect(policy, envs, max(args.collect, *args.batches), beta=1.0, seed=0)
            seconds = time.perf_counter() - start
        finally:
            envs.close()
        frames = int(rollout.valid.sum())
        print(f"expert collection: {frames / seconds:.0f} frames/s ({rollout.num_episodes} episodes, "
              f"{frames} frames, env only: beta = 1 skips the policy)")
        save_episodes(data, rollout.split())
        print("| batch (episodes) | train frames/s | peak RSS MB |")
        print("|---:|---:|---:|")
        for batch in args.batches:
            row = _train_row(args, data, batch, args.threads)
            print(f"| {batch} | {row['frames_per_s']:.0f} | {row['peak_rss_mb']:.0f} |", flush=True)
        if args.profile:
            row = _train_row(args, data, 5, args.threads, profile=True)
            print("| one update, batch 5 | share of self CPU time |")
            print("|---|---:|")
            for group, share in row["profile"].items():
                print(f"| {group} | {share:.0%} |", flush=True)
        if args.busy_threads:
            import multiprocessing

            spinner = multiprocessing.Process(target=_spin, daemon=True)
            spinner.start()
            try:
                rows = {t: _train_row(args, data, 5, t) for t in args.busy_threads}
            finally:
                spinner.terminate()
            base = rows[args.busy_threads[0]]["frames_per_s"]
            print("| threads, one core busy | train frames/s (batch 5) | ratio |")
            print("|---:|---:|---:|")
            for t, row in rows.items():
                print(f"| {t} | {row['frames_per_s']:.0f} | {row['frames_per_s'] / base:.2f} |", flush=True)
    if args.checkpoint:
        from vln.checkpoints import load_checkpoint

        policy.load_state_dict(load_checkpoint(args.checkpoint)["policy"])
    split = benchmark.eval_splits[-1]
    print(f"| eval envs | {split} episodes/s | steps/s | ratio | SR |")
    print("|---|---:|---:|---:|---:|")
    base = None
    rows = ((1, True, False), (2, True, False), (8, False, False), (8, False, True))
    for num_envs, async_envs, expert in rows:
        # evaluation skips the env's expert unless the policy reads it: the last row pretends it
        # does (CMA ignores the extra input), which is what every evaluation cost before
        policy.uses_expert = expert
        start = time.perf_counter()
        summary, records = evaluate(policy, benchmark, split, num_envs=num_envs, async_envs=async_envs,
                                    max_episodes=args.eval_episodes)
        seconds = time.perf_counter() - start
        steps = sum(r["steps"] for r in records)
        base = base or len(records) / seconds
        where = ("processes" if async_envs else "in this process") + (", expert followed" if expert else "")
        print(f"| {num_envs} ({where}) | {len(records) / seconds:.2f} | {steps / seconds:.0f} | "
              f"{len(records) / seconds / base:.2f} | {summary['sr']:.3f} |", flush=True)

if __name__ == "__main__":
    main()
