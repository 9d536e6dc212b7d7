"""Misra et al.'s (2017) contextual bandit: policy gradient on the immediate (shaped) reward.

The policy acts on training episodes, sampling from its own distribution; every step's action is
then reinforced by the reward it received at once, ``r_t · ∇ log π(a_t | s_t)``, with no return
and no baseline: the shaping terms (F1 distance potential, F2 demonstration look-back, set by
``env.reward_shaping``) make the immediate reward informative enough. An entropy bonus λ = 0.1
(H(p_b) + H(p_d) for Misra's factored heads) keeps exploration going. Adam, lr 2.5e-4, each
gradient tensor clipped to norm 5, one update per ~``batch_size`` steps of collected episodes
(+ Σ loss_factor · aux loss on the same forward pass).

Initialisation, as the paper's: ``init_epochs`` epochs of SUPERVISED (lr 1e-3), then the
direction head is re-drawn (policies without one keep their weights). ``init_epochs=0`` with the
run's ``checkpoint=`` pointing at a SUPERVISED run starts from its weights instead.

Model selection, checkpoints and resume: ``supervised.Run`` (dev distance error after every
epoch; the best weights are left in the policy). ``reinforce.py`` is this loop with the return
in place of the immediate reward.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from vln.errors import UserError
from vln.interfaces import TrainContext
from vln.plugins.trainers.supervised import Run, entropy, grouped, masked_mean, supervised_epoch
from vln.progress import progress
from vln.rollout import Rollout, collect

RL_TAG = 10_000  # env-order tags of the RL epochs, apart from those of the supervised start


def immediate_reward(batch: Rollout) -> Tensor:
    return batch.rewards * batch.valid


class BanditTrainer:
    name = "bandit"

    def __init__(self, cfg: Any) -> None:
        if int(cfg.epochs) < 0 or int(cfg.init_epochs) < 0 or int(cfg.batch_size) < 1:
            raise UserError(f"trainer={self.name}: epochs and init_epochs must be >= 0, batch_size >= 1")
        self.cfg = cfg

    def target(self, batch: Rollout) -> Tensor:
        """What multiplies ∇ log π(a_t | s_t) at each step."""
        return immediate_reward(batch)

    def fit(self, ctx: TrainContext) -> None:
        cfg = self.cfg
        run = Run(ctx, cfg, self.name, float(cfg.init_lr))
        if not run.resume():
            run.position = {"phase": "init", "epoch": 0}
        if run.position["phase"] == "init":
            for epoch in range(int(run.position["epoch"]), int(cfg.init_epochs)):
                episodes = int(cfg.init_episodes) or run.episodes_per_epoch()
                logs = supervised_epoch(run, tag=epoch, episodes=episodes,
                                        description=f"{self.name} init: supervised epoch {epoch + 1}")
                ctx.logger.log_metrics(run.step, {f"init/{k}": v for k, v in logs.items()})
                run.position = {"phase": "init", "epoch": epoch + 1}
                run.save()
            if bool(cfg.reset_direction_head) and hasattr(run.policy, "reset_direction_head"):
                run.policy.reset_direction_head()
            run.set_lr(float(cfg.lr))
            run.finish_epoch({"phase": "rl", "epoch": 0})
        for epoch in range(int(run.position["epoch"]), int(cfg.epochs)):
            ctx.logger.log_metrics(run.step, self.epoch(run, epoch))
            run.finish_epoch({"phase": "rl", "epoch": epoch + 1})
        run.restore_best()

    def epoch(self, run: Run, epoch: int) -> dict[str, float]:
        """Act ``episodes_per_epoch`` training episodes with the current policy, learning as it goes."""
        cfg = self.cfg
        total = run.episodes_per_epoch()
        envs = run.envs(RL_TAG + epoch)
        generator = torch.Generator().manual_seed(int(run.ctx.seed) * 100_003 + RL_TAG + epoch)
        returns: list[float] = []
        metrics: list[float] = []
        try:
            with progress(total, f"{self.name} epoch {epoch + 1}/{cfg.epochs}") as bar:
                done = 0
                while done < total:
                    n = min(int(cfg.collect_episodes), total - done)
                    rollout = collect(run.policy, envs, n, generator=generator)
                    returns += rollout.rewards.sum(0).tolist()
                    metrics += [float(i["metrics"][run.metric]) for i in rollout.infos
                                if run.metric in i.get("metrics", {})]
                    parts = rollout.split()
                    for batch in grouped([parts[i] for i in run.rng.permutation(n)], int(cfg.batch_size)):
                        logs = self.update(run, batch.to(run.device))
                        bar.set(loss=logs["loss/task"])
                    done += n
                    bar.advance(n)
        finally:
            envs.close()
        logs = {"train/return": float(np.mean(returns)), "train/epoch": float(epoch)}
        if metrics:
            logs[f"train/{run.metric}"] = float(np.mean(metrics))
        return logs

    def update(self, run: Run, batch: Rollout) -> dict[str, float]:
        run.policy.train()
        out = run.forward(batch)
        log_probs = F.log_softmax(out.logits.float(), -1)
        taken = log_probs.gather(-1, batch.actions.unsqueeze(-1)).squeeze(-1)
        target = self.target(batch)
        pg = masked_mean(-target * taken, batch.valid)
        ent = masked_mean(entropy(out), batch.valid)
        loss = pg - float(self.cfg.entropy) * ent
        return run.update(loss, out, batch, {"loss/pg": float(pg.detach()), "entropy": float(ent.detach()),
                                             "train/target": float(masked_mean(target, batch.valid))})


def factory(cfg: Any, **_: Any) -> BanditTrainer:
    return BanditTrainer(cfg)
