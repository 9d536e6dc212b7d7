"""Frames/s of the visual encoders' forward pass: what acting, evaluation and feature caching cost.

    python benchmarks/visual.py [--sizes 64 128] [--batches 1 16] [--seconds 3] [encoder ...]

Each encoder (``cnn``, ``efficientnet`` by default: the trained CPU default and the frozen
ImageNet EfficientNet-Lite0 with the depth CNN) runs on RGB-D frames of each size, in inference
mode with one torch thread, at batch 1 (one environment acting) and at a larger batch (feature
caching, several environments). Frames/s and the ratio to ``cnn`` at the same size and batch.
"""

from __future__ import annotations

import argparse
import platform
import time

import torch


def frames_per_second(encoder: torch.nn.Module, size: int, batch: int, seconds: float) -> float:
    obs = {"rgb": torch.randint(0, 256, (batch, size, size, 3), dtype=torch.uint8),
           "depth": torch.rand(batch, size, size, 1)}
    with torch.inference_mode():
        encoder(obs)
        frames, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds:
            encoder(obs)
            frames += batch
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("encoders", nargs="*", default=["cnn", "efficientnet"])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16])
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args()

    from omegaconf import OmegaConf

    from vln import plugin_manager

    torch.set_num_threads(1)
    registry = plugin_manager.load()
    print(f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread")
    print("| encoder | frame | batch | frames/s | × cnn |\n|---|---|---:|---:|---:|")
    baseline: dict[tuple[int, int], float] = {}
    for name in args.encoders:
        component = registry.get("visual_encoders", name)
        encoder = component.build(OmegaConf.structured(component.config)).eval()
        for size in args.sizes:
            for batch in args.batches:
                fps = frames_per_second(encoder, size, batch, args.seconds)
                baseline.setdefault((size, batch), fps)
                print(f"| {name} | {size}² | {batch} | {fps:,.0f} | {fps / baseline[size, batch]:.2f} |")


if __name__ == "__main__":
    main()
