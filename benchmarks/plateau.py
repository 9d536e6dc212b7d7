"""How long a policy imitates from vision alone before it reads: the language probe on TinyNav.

    python benchmarks/plateau.py [--epochs 30] [--seeds 0,1,2] [--every 2] [variant ...]

TinyNav (``tests/agents_tiny.py``) is a 5x5 grid with a red and a blue square, and the instruction
("go to the red square") is the only thing that says which is the goal. Each variant trains a tiny
CMA or Seq2Seq by teacher forcing on its 64 training episodes (the imitation trainer, Adam 3e-3,
batches of 4, the settings of the tests' probe test) and prints ``language/gain`` (README, Agents)
after every ``--every``-th epoch, one line per seed, then the first epoch at which the gain
reaches 0.05. The default agent on the rooms benchmark has the same plateau at a cost of minutes
per epoch; here an epoch takes half a second, so a change meant to make an agent read sooner can
be tried in seconds first. Variants are ``policy field=value`` or ``trainer field=value`` sets:
"""

from __future__ import annotations

import argparse
import logging
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

VARIANTS: dict[str, tuple[str, dict[str, Any], dict[str, Any]]] = {
    "cma": ("cma", {}, {}),
    "seq2seq": ("seq2seq", {}, {}),
    "lr=1e-2": ("cma", {}, {"lr": 1e-2}),
    "lr=1e-3": ("cma", {}, {"lr": 1e-3}),
    "inflection_weight=1": ("cma", {}, {"inflection_weight": 1.0}),
    "batch_size=1": ("cma", {}, {"batch_size": 1}),
    "prev_action_size=1": ("cma", {"prev_action_size": 1}, {}),
    "hidden_size=64": ("cma", {"hidden_size": 64}, {}),
    "frozen_vision": ("cma", {"vision": "all"}, {}),  # the visual encoder stays at its random init
}
__doc__ += "".join(f"\n    {name}" for name in VARIANTS)
READS = 0.05


def run(name: str, seed: int, epochs: int) -> list[float]:
    import torch
    from agents_tiny import ListLogger, TinyNav, build_policy, make_ctx
    from omegaconf import OmegaConf

    from vln.plugins.trainers import ImitationConfig
    from vln.plugins.trainers.imitation import ImitationTrainer

    torch.set_num_threads(1)
    kind, policy_overrides, trainer_overrides = VARIANTS[name]
    policy = build_policy(kind, seed=seed, **policy_overrides)
    logger = ListLogger()
    cfg = ImitationConfig(**{"epochs": epochs, "batch_size": 4, "lr": 3e-3, **trainer_overrides})
    with tempfile.TemporaryDirectory() as run_dir:
        ImitationTrainer(OmegaConf.structured(cfg)).fit(
            make_ctx(run_dir, policy, TinyNav(train=64, val=8), logger=logger, seed=seed))
    return logger.series("language/gain")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated")
    parser.add_argument("--every", type=int, default=2, help="print the gain after every n-th epoch")
    parser.add_argument("variants", nargs="*", default=["cma"], metavar="variant")
    args = parser.parse_args()
    unknown = [v for v in args.variants if v not in VARIANTS]
    if unknown:
        parser.error(f"unknown variant {unknown[0]!r}; choose from {', '.join(VARIANTS)}")
    logging.disable(logging.INFO)  # the trainer's progress lines
    print(f"# {platform.machine()}, Python {platform.python_version()}, one thread; "
          f"gain after epochs {args.every}, {2 * args.every}, ... {args.epochs}")
    for name in args.variants:
        for seed in (int(x) for x in args.seeds.split(",")):
            start = time.perf_counter()
            gains = run(name, seed, args.epochs)
            reads = next((i + 1 for i, g in enumerate(gains) if g >= READS), None)
            shown = " ".join(f"{g:5.2f}" for g in gains[args.every - 1::args.every])
            when = f"gain >= {READS} at epoch {reads}" if reads else f"gain < {READS} throughout"
            seconds = time.perf_counter() - start
            print(f"{name:20s} seed {seed}: {shown} | {when} | {seconds:.0f} s", flush=True)


if __name__ == "__main__":
    main()
