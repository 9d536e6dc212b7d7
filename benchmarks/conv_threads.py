"""Whether the default agent's CNNs give one thread's gradients at more threads, and how fast.

    python benchmarks/conv_threads.py [--threads 1 2 4] [--frames 60] [--repeats 5] [overrides...]

A training update's convolutions split well over threads, its GRUs' small products do not; the
convolutions alone on a second core would make the default run faster, but only where they then
reduce in one thread's order, or the same seed trains to other weights on a machine with more
cores. oneDNN picks its kernels by the CPU, so the answer is the machine's: this prints, for each
CNN of the policy the config builds (the default's RGB, depth and room-head CNNs), whether the
forward pass and each parameter's gradient on a batch of frames equal one thread's bit for bit,
and the pass's time as a ratio to one thread's.
"""

from __future__ import annotations

import argparse
import copy
import platform
import time

import torch
from torch import nn
from train import build, compose

from vln.plugins.encoders.visual import SimpleCNN


def passes(cnn: nn.Module, x: torch.Tensor, threads: int,
           repeats: int) -> tuple[list[torch.Tensor], float]:
    """The forward output and parameter gradients of one pass of a copy of ``cnn``, and the median
    seconds of a pass."""
    torch.set_num_threads(threads)
    cnn = copy.deepcopy(cnn)
    seconds = []
    for _ in range(repeats + 1):  # the first pass, oneDNN's kernel set-up, is not timed
        cnn.zero_grad()
        start = time.perf_counter()
        out = cnn(x)
        out.square().sum().backward()
        seconds.append(time.perf_counter() - start)
    return [out.detach(), *(p.grad for p in cnn.parameters())], sorted(seconds[1:])[repeats // 2]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--frames", type=int, default=60, help="frames a pass (an update's share)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides of the default config")
    args = parser.parse_args()
    cfg = compose(args.overrides)
    torch.manual_seed(0)
    _, policy = build(cfg)
    print(f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
          f"{torch.backends.cpu.get_cpu_capability()}")
    print("| CNN | threads | forward = 1 thread's | gradients = 1 thread's | pass ms | ratio |")
    print("|:---|---:|:---|:---|---:|---:|")
    for name, cnn in policy.named_modules():
        if not isinstance(cnn, SimpleCNN):
            continue
        convs = [m for m in cnn.modules() if isinstance(m, nn.Conv2d)]
        label = f"{name} ({convs[0].in_channels} → {'/'.join(str(c.out_channels) for c in convs)})"
        size = int(cfg.env.resolution)
        # channels-last, as the encoders pass frames
        x = torch.rand(args.frames, size, size, convs[0].in_channels).permute(0, 3, 1, 2)
        runs = {t: passes(cnn, x, t, args.repeats) for t in args.threads}
        first, first_s = runs[args.threads[0]]
        for threads, (tensors, s) in runs.items():
            same = [torch.equal(a, b) for a, b in zip(first, tensors, strict=True)]
            grads = "all" if all(same[1:]) else f"{sum(same[1:])} of {len(same) - 1}"
            print(f"| {label} | {threads} | {'yes' if same[0] else 'no'} | {grads} | {s * 1e3:.0f} | "
                  f"{first_s / s:.2f} |", flush=True)


if __name__ == "__main__":
    main()
