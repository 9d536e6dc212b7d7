"""Training-time and memory overhead of the auxiliary tasks, each alone and the four together.

One "update" is what a trainer does per batch: a forward pass of a CMA-sized recurrent core over a
T x B rollout of padded VLN episodes, cross-entropy against the expert's actions, the aux losses
(``vln.plugins.auxtasks.objective``), backward, Adam step. The core is a stand-in with CMA's
sizes (VLN-CE: RGB 256 + depth 128 visual embedding, 32-d previous action, two 512-d GRUs, 4
actions) fed precomputed frame features, so the ratios are of the recurrent part of training;
with a CNN or ResNet in the loop the baseline is larger and every ratio closer to 1.

Each configuration runs in its own subprocess so its peak RSS (``resource.getrusage``) is its own.
Time is the process's CPU time per update (median), single-threaded by default: on a machine shared
with other jobs wall time mostly measures the neighbours; wall time is printed beside it.
Usage: ``python benchmarks/aux.py [--steps 60 --batch 8 --updates 20 --threads 1]``.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from typing import Any

CONFIGS: dict[str, tuple[list[str], str]] = {
    "none": ([], "shared"),
    "cpca": (["cpca"], "shared"),
    "pbl": (["pbl"], "shared"),
    "gid": (["gid"], "shared"),
    "adp": (["adp"], "shared"),
    "progress": (["progress"], "shared"),
    "all four": (["cpca", "pbl", "gid", "adp"], "shared"),
    "all four + attention fusion": (["cpca", "pbl", "gid", "adp"], "attention"),
}
FRAME, RGB, DEPTH, ACTION, HIDDEN, NUM_ACTIONS = 1024, 256, 128, 32, 512, 4


def _measure(name: str, steps: int, batch: int, updates: int, warmup: int) -> dict[str, Any]:
    import torch
    from omegaconf import OmegaConf
    from torch import nn

    from vln import plugin_manager
    from vln.interfaces import PolicyOutput
    from vln.plugins.auxtasks import fusion_entropy_coef
    from vln.plugins.auxtasks.fusion import build_fusion
    from vln.plugins.auxtasks.objective import aux_objective

    torch.manual_seed(0)
    tasks, mode = CONFIGS[name]
    registry = plugin_manager.load()
    aux_cfg = OmegaConf.create({"tasks": {t: {} for t in tasks}, "fusion": mode})
    visual_size, input_size = RGB + DEPTH, RGB + DEPTH + ACTION

    class Core(nn.Module):
        """CMA's recurrent part: state GRU over [rgb, depth, prev action], second GRU, action head."""

        def __init__(self) -> None:
            super().__init__()
            self.visual = nn.Sequential(nn.Linear(FRAME, visual_size), nn.ReLU())
            self.prev_action = nn.Embedding(NUM_ACTIONS + 1, ACTION)
            self.fusion = build_fusion(aux_cfg, input_size=input_size, hidden_size=HIDDEN)
            self.state = nn.GRU(input_size, HIDDEN) if self.fusion is None else None
            self.compress = nn.Sequential(nn.Linear(HIDDEN + visual_size + ACTION, HIDDEN), nn.ReLU())
            self.second = nn.GRU(HIDDEN, HIDDEN)
            self.head = nn.Linear(HIDDEN, NUM_ACTIONS)

        def forward(self, frames, prev_actions, not_done, valid) -> PolicyOutput:
            phi = self.visual(frames)
            x = torch.cat([phi, self.prev_action(prev_actions)], -1)
            extras: dict[str, Any] = {}
            if self.fusion is None:
                belief, _ = self.state(x)
            else:
                fused = self.fusion.sequence(x, x, not_done, valid=valid)
                belief = fused.fused
                extras = self.fusion.extras(fused)
            second, _ = self.second(self.compress(torch.cat([belief, x], -1)))
            return PolicyOutput(self.head(second), None, belief, phi, extras)

    core = Core()
    aux = {t: registry.get("aux_tasks", t).build(
        OmegaConf.structured(registry.get("aux_tasks", t).config),
        belief_size=HIDDEN, visual_size=visual_size, num_actions=NUM_ACTIONS) for t in tasks}
    parameters = list(core.parameters()) + [p for task in aux.values() for p in task.parameters()]
    optimizer = torch.optim.Adam(parameters, lr=2.5e-4)

    g = torch.Generator().manual_seed(1)
    frames = torch.randn(steps, batch, FRAME, generator=g)
    actions = torch.randint(0, NUM_ACTIONS, (steps, batch), generator=g)
    prev_actions = torch.cat([torch.full((1, batch), NUM_ACTIONS), actions[:-1]])
    lengths = torch.randint(steps // 2, steps + 1, (batch,), generator=g)
    valid = torch.arange(steps)[:, None] < lengths[None, :]
    not_done = torch.ones(steps, batch, dtype=torch.bool)
    not_done[0] = False
    progress = torch.linspace(1, 0, steps)[:, None].expand(steps, batch).contiguous()
    coef = fusion_entropy_coef(OmegaConf.create({}))

    cpu, wall = [], []
    for update in range(warmup + updates):
        start, start_wall = time.process_time(), time.perf_counter()
        out = core(frames, prev_actions, not_done, valid)
        task_loss = nn.functional.cross_entropy(out.logits[valid], actions[valid])
        aux_loss, _ = aux_objective(aux, out, actions=actions, not_done=not_done, valid=valid,
                                    extras={"progress_target": progress}, fusion_entropy_coef=coef)
        optimizer.zero_grad()
        (task_loss + aux_loss).backward()
        optimizer.step()
        if update >= warmup:
            cpu.append(time.process_time() - start)
            wall.append(time.perf_counter() - start_wall)
    return {"name": name, "ms": 1000 * statistics.median(cpu), "wall_ms": 1000 * statistics.median(wall),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "params": sum(p.numel() for p in parameters)}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=60, help="T, steps per episode (padded)")
    parser.add_argument("--batch", type=int, default=8, help="B, episodes per update")
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1, help="torch threads per measurement")
    parser.add_argument("--one", choices=list(CONFIGS), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.one is not None:
        import torch

        torch.set_num_threads(args.threads)
        print(json.dumps(_measure(args.one, args.steps, args.batch, args.updates, args.warmup)))
        return
    rows = []
    for name in CONFIGS:
        command = [sys.executable, __file__, "--one", name, "--steps", str(args.steps), "--batch",
                   str(args.batch), "--updates", str(args.updates), "--warmup", str(args.warmup),
                   "--threads", str(args.threads)]
        rows.append(json.loads(subprocess.run(command, check=True, capture_output=True,
                                              text=True).stdout.strip().splitlines()[-1]))
    base = rows[0]
    print(f"T={args.steps} B={args.batch}, belief 512, visual 384, median of {args.updates} updates, "
          f"{args.threads} torch thread(s)")
    print("| aux | CPU ms / update | x CPU time | wall ms | peak RSS MB | +RSS MB | +params |")
    print("|---|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['name']} | {row['ms']:.1f} | {row['ms'] / base['ms']:.2f} | {row['wall_ms']:.0f} | "
              f"{row['peak_rss_mb']:.0f} | {row['peak_rss_mb'] - base['peak_rss_mb']:+.0f} | "
              f"{row['params'] - base['params']:+,} |")


if __name__ == "__main__":
    main()
