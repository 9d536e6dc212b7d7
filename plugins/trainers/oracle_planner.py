"""Supervised training of ``policy=oracle_planner``'s two heads (Misra et al. 2017's oracle-planner
system): from the first observation and the instruction, which block moves (cross-entropy over 20)
and where it goes (squared error of the goal x-z, in block lengths); the A* planner inside the
policy does the rest, so no action is ever imitated.

Each epoch reads the start observation of ``episodes_per_epoch`` shuffled training episodes (the
blocks env's reset, whose episode holds the labels), in minibatches of ``batch_size``; Adam at
``lr``. Model selection on the dev distance error after every epoch (the planner executing the
predictions), checkpoints and resume: ``supervised.Run``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from vln import preemption
from vln.errors import UserError
from vln.interfaces import TrainContext
from vln.plugins.trainers.supervised import Run
from vln.progress import progress


class OraclePlannerTrainer:
    def __init__(self, cfg: Any) -> None:
        if int(cfg.epochs) < 0 or int(cfg.batch_size) < 1:
            raise UserError("trainer=oracle_planner: epochs must be >= 0 and batch_size >= 1")
        self.cfg = cfg

    def fit(self, ctx: TrainContext) -> None:
        if not hasattr(ctx.policy, "predict"):
            raise UserError("trainer=oracle_planner trains policy=oracle_planner (block and target heads)")
        run = Run(ctx, self.cfg, "oracle_planner", float(self.cfg.lr))
        run.resume()
        for epoch in range(int(run.position["epoch"]), int(self.cfg.epochs)):
            ctx.logger.log_metrics(run.step, self.epoch(run, epoch))
            run.finish_epoch({"epoch": epoch + 1})
        run.restore_best()

    def epoch(self, run: Run, epoch: int) -> dict[str, float]:
        benchmark, cfg = run.ctx.benchmark, self.cfg
        env = benchmark.make_env(benchmark.train_split, seed=int(run.ctx.seed) * 100_003 + epoch,
                                 shuffle=True)
        total = run.episodes_per_epoch()
        losses: list[float] = []
        with progress(total, f"oracle planner epoch {epoch + 1}/{cfg.epochs}") as bar:
            for start in range(0, total, int(cfg.batch_size)):
                rgb, texts, blocks, targets, sides = [], [], [], [], []
                for _ in range(min(int(cfg.batch_size), total - start)):
                    obs, _ = env.reset()
                    episode = getattr(env, "episode", None)
                    if episode is None:
                        raise UserError("trainer=oracle_planner needs the blocks env (its episode labels)")
                    rgb.append(obs["rgb"])
                    texts.append(obs["instruction"])
                    blocks.append(episode.block)
                    targets.append(episode.goal[episode.block])
                    sides.append(episode.side_length)
                run.policy.train()
                text = run.policy.encode_instruction(texts)[0][:, 0]
                block_logits, target, _, _ = run.policy.predict(
                    {"rgb": torch.from_numpy(np.stack(rgb)).to(run.device)}, text)
                block_loss = F.cross_entropy(block_logits, torch.tensor(blocks, device=run.device))
                scale = torch.tensor(sides, dtype=torch.float32, device=run.device)[:, None]
                goal = torch.tensor(np.stack(targets), dtype=torch.float32, device=run.device)
                target_loss = (((target - goal) / scale) ** 2).sum(-1).mean()
                logs = self.update(run, block_loss + float(cfg.target_weight) * target_loss,
                                   {"loss/block": float(block_loss.detach()),
                                    "loss/target": float(target_loss.detach())})
                losses.append(logs["loss/task"])
                bar.advance(len(blocks))
                bar.set(loss=logs["loss/task"])
        return {"train/loss": float(np.mean(losses)), "train/epoch": float(epoch)}

    @staticmethod
    def update(run: Run, loss: torch.Tensor, logs: dict[str, float]) -> dict[str, float]:
        """One Adam step (no aux tasks: the planner's heads see one step per episode)."""
        if not bool(torch.isfinite(loss)):
            raise UserError(f"trainer=oracle_planner: non-finite loss at update {run.step + 1}")
        run.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        run.optimizer.step()
        run.step += 1
        logs["loss/task"] = float(loss.detach())
        run.ctx.logger.log_metrics(run.step, logs)
        preemption.check(run.save)
        return logs


def factory(cfg: Any, **_: Any) -> OraclePlannerTrainer:
    return OraclePlannerTrainer(cfg)
