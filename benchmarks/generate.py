"""Generation time of the rooms benchmark (default config unless overridden).

    python benchmarks/generate.py [--workers 2] [--repeat 1] [--play] [key=value ...]

Generates into a fresh temporary folder each time (never the cache), then prints wall time, CPU
time of this process and its workers, houses, episodes per split, path statistics and vocabulary.
``--play`` then plays every val episode with the simulator's expert, with STOP and with uniformly
random actions, and prints their SR. ``key=value`` overrides any ``RoomsConfig`` field, e.g.
``train_houses=60``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import tempfile
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from vln.plugins.envs.rooms import RoomsConfig, generate, make_benchmark


def _parse(overrides: list[str]) -> RoomsConfig:
    types = {f.name: f.type for f in fields(RoomsConfig)}
    values = {}
    for item in overrides:
        key, _, value = item.partition("=")
        if key not in types:
            raise SystemExit(f"unknown RoomsConfig field {key!r}")
        values[key] = json.loads(value) if value[:1] in "0123456789-[{tf" else value
    return RoomsConfig(**values)


def _cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _play(cfg: RoomsConfig, data_dir: Path) -> None:
    bench = make_benchmark(OmegaConf.structured(cfg), seed=0, data_dir=data_dir)
    rng = np.random.default_rng(0)
    policies = {
        "expert": lambda info: info["expert_action"],
        "stop": lambda info: 0,
        "random": lambda info: int(rng.integers(4)),
    }
    for split in bench.eval_splits:
        env = bench.make_env(split)
        n = len(bench.episodes(split))
        for name, policy in policies.items():
            sr, steps, t0 = [], 0, time.perf_counter()
            for _ in range(n):
                _, info = env.reset()
                done = False
                while not done:
                    _, _, term, trunc, info = env.step(policy(info))
                    steps += 1
                    done = term or trunc
                sr.append(info["metrics"]["sr"])
            rate = steps / (time.perf_counter() - t0)
            print(f"  {split:10s} {name:6s} SR {np.mean(sr):.3f} over {n} episodes ({rate:.0f} steps/s wall)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--play", action="store_true", help="SR of expert / STOP / random on the val splits")
    ap.add_argument("overrides", nargs="*")
    args = ap.parse_args()
    cfg = _parse(args.overrides)
    if args.workers is not None:
        cfg.workers = args.workers
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    for run in range(args.repeat):
        tmp = Path(tempfile.mkdtemp(prefix="vln-rooms-bench-"))
        try:
            cpu0, t0 = _cpu(), time.perf_counter()
            out = generate(cfg, tmp, progress=False)
            wall, cpu = time.perf_counter() - t0, _cpu() - cpu0
            summary = json.loads((out / "dataset.json").read_text())
            if args.play and run == args.repeat - 1:
                _play(cfg, tmp)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        houses = cfg.train_houses + cfg.val_unseen_houses + cfg.test_houses
        print(
            f"run {run}: {wall:.1f} s wall, {cpu:.1f} s CPU, {houses} houses, {cfg.workers} workers "
            f"({cpu / houses:.2f} CPU s per house)"
        )
    for split, s in summary["splits"].items():
        print(
            f"  {split:10s} {s['episodes']:5d} episodes {s['paths']:4d} paths {s['scenes']:3d} scenes  "
            f"geodesic mean {s['mean_geodesic']:.2f} m [{s['min_geodesic']:.1f}, {s['max_geodesic']:.1f}]  "
            f"crossing a doorway {s['crosses_door']:.2f}  expert steps {s['mean_expert_steps']:.1f}"
        )
    print(f"  vocabulary {summary['vocabulary_size']} words, dataset {summary['hash']}")


if __name__ == "__main__":
    main()
