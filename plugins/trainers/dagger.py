"""DAgger (Ross et al. 2011) as VLN-CE trains it: aggregate episodes acted by a policy/expert mixture.

Iteration i acts ``update_size`` training episodes executing the expert's action with probability
β = p^i (β = 1 at i = 0: pure teacher forcing; VLN-CE's p = 0.75) and the current policy's sampled
action otherwise, labels every visited step with the expert's action, adds the episodes to the
data of all previous iterations and trains ``epochs`` passes over the aggregate. The policy thus
learns to recover from the states its own mistakes lead to, which teacher forcing never shows it.

Where the visual encoder is frozen the stored episodes hold its features, not the images
(VLN-CE's LMDB of ResNet features), which also makes each epoch cheaper. Loss, inflection
weighting, checkpoints and resume are the imitation trainer's (``imitation.Learner``).
"""

from __future__ import annotations

from typing import Any

from vln.errors import UserError
from vln.interfaces import TrainContext
from vln.plugins.trainers.imitation import (
    Aggregate,
    Learner,
    check_config,
    collect_dataset,
    episode_summary,
    num_batches,
)


def beta_schedule(p: float, iteration: int) -> float:
    """β = p^i; p = 0 means never the expert (Python's 0.0 ** 0 would be 1)."""
    return 0.0 if p == 0.0 else float(p) ** iteration


class DaggerTrainer:
    def __init__(self, cfg: Any) -> None:
        if not 0.0 <= float(cfg.p) <= 1.0:
            raise UserError(f"trainer.p must be in [0, 1] (beta = p^iteration), got {cfg.p}")
        if int(cfg.iterations) < 1 or int(cfg.update_size) < 1:
            raise UserError(f"trainer.iterations and trainer.update_size must be >= 1, got "
                            f"{cfg.iterations} and {cfg.update_size}")
        check_config(cfg)
        self.cfg = cfg

    def fit(self, ctx: TrainContext) -> None:
        cfg = self.cfg
        updates = int(cfg.epochs) * sum(num_batches(int(cfg.update_size) * (i + 1), int(cfg.batch_size))
                                        for i in range(int(cfg.iterations)))
        learner = Learner(ctx, cfg, "dagger", updates)
        iteration, epoch = learner.position["iteration"], learner.position["epoch"]
        if epoch >= int(cfg.epochs):  # the checkpoint closed an iteration: the next one starts
            iteration, epoch = iteration + 1, 0
        if iteration >= int(cfg.iterations):
            return
        data = Aggregate()
        for it in range(int(cfg.iterations)):
            beta = beta_schedule(float(cfg.p), it + int(cfg.start_iteration))
            round_episodes = collect_dataset(ctx, cfg, iteration=it, beta=beta,
                                             num_episodes=int(cfg.update_size),
                                             description=f"dagger it {it}: collect (beta={beta:.3f})",
                                             save=learner.save)
            data.add(round_episodes)
            if it == 0:
                learner.pretrain_room_head(data)
            if it < iteration:
                continue  # a resumed run reloading the rounds it has already trained on
            logs = {**episode_summary(round_episodes, "collect"), "dagger/beta": beta,
                    "dagger/episodes": float(len(data))}
            learner.train_epochs(data, iteration=it, start_epoch=epoch if it == iteration else 0,
                                 epochs=int(cfg.epochs), extra_logs=logs)
        learner.finish()


def factory(cfg: Any, **_: Any) -> DaggerTrainer:
    return DaggerTrainer(cfg)
