"""Teacher forcing (VLN-CE's imitation learning): expert episodes collected once, then epochs over them.

The expert's episodes (β = 1: every executed action is the expert's) are collected once from the
training split and stored in the run dir; the policy is then trained for ``epochs`` passes over
them in shuffled batches of whole episodes, with the cross-entropy against the expert's action at
every step, inflection-weighted (Wijmans et al. 2019, as VLN-CE): steps where the expert's action
changes from the previous step weigh ``inflection_weight`` (3.2 on R2R, 1.9 on RxR), the rest 1,
and each episode's loss is normalised by its total weight before averaging over the batch.

Total loss = task loss (+ the progress monitor's, when the policy has one) + Σ β_i · aux loss_i
(+ ``rl_weight`` · the policy-gradient term on the policy's own steps + its critic's squared error,
when ``rl_weight`` > 0: DAgger's rounds after the first).

This file also holds what ``dagger.py`` reuses, since DAgger is this loop plus data aggregation:
``Learner`` (optimizer, RNG, checkpoints, one update, one epoch) and ``collect_dataset``.

Resume: a checkpoint after every epoch (and after the update or the collected episode during which
SIGTERM/SIGUSR1 arrived, ``vln.preemption``) holds the weights, the optimizer, the trainer's
position (iteration, epoch, batch) and the torch and numpy RNG states, including the numpy state
the epoch's shuffle was drawn from; the collected episodes are files in
``<run_dir>/trainer_data``. A resumed run reloads them and continues with the next update exactly
as the uninterrupted run would: collection uses its own seeded generator and fresh envs, never the
training RNG.

Several processes (torchrun): each rank collects from its own shard of the training split into its
own files, gradients are averaged by ``vln.distributed.wrap``, and rank 0 writes checkpoints.
"""

from __future__ import annotations

import bisect
import contextlib
import inspect
import json
import math
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from vln import distributed, preemption
from vln.checkpoints import load_weights
from vln.errors import UserError
from vln.interfaces import TrainContext, stop_action
from vln.io import atomic_write_json
from vln.plugins.auxtasks import fusion_entropy_coef
from vln.plugins.auxtasks.objective import aux_objective
from vln.plugins.auxtasks.progress import progress_target
from vln.plugins.envs.vlnce.simulator import MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
from vln.plugins.trainers.optimizer import adam
from vln.progress import progress
from vln.rollout import (
    MISSING_EXPERT,
    EpisodeFile,
    Rollout,
    make_vector_env,
    returns_to_go,
    run_episodes,
    save_episodes,
    spread,
)

DATA_DIR = "trainer_data"


def inflection_weights(expert_actions: torch.Tensor, valid: torch.Tensor, coef: float) -> torch.Tensor:
    """(T, B) weights: ``coef`` at t = 0 and where the expert's action differs from the step before.

    Padding and steps with no expert label weigh 0.
    """
    changed = torch.ones_like(valid)
    changed[1:] = expert_actions[1:] != expert_actions[:-1]
    weights = 1.0 + (float(coef) - 1.0) * changed.float()
    return weights * (valid & (expert_actions != MISSING_EXPERT)).float()


CLIP = 0.2  # PPO's ε (Schulman et al. 2017)


def stop_weights(expert_actions: torch.Tensor, stop: int, coef: float) -> torch.Tensor:
    """(T, B) factors of the imitation weights: ``coef`` where the expert says STOP, 1 elsewhere.

    An episode has one STOP label among some forty steps, so the loss teaches walking far more than
    where to end; on the embedded benchmark the agents walk twice the route and nDTW follows path
    length (docs/agents.md, "The STOP label weighted").
    """
    return torch.where(expert_actions == stop, float(coef), 1.0)


def policy_gradient_loss(logits: torch.Tensor, actions: torch.Tensor, advantages: torch.Tensor,
                         behaviour_logp: torch.Tensor, own: torch.Tensor) -> torch.Tensor:
    """PPO's clipped surrogate on the (T, B) steps ``own`` marks: each action's advantage (its
    return to the episode's end less the critic's value), divided by their spread so the scale
    stays that of the imitation loss, times the ratio of its probability now to when it was
    sampled, clipped to 1 ± ``CLIP``. A round's episodes are trained on for several epochs: plain
    REINFORCE on them pushed the probability of actions with a negative advantage on towards 0
    long after the sample said anything, and with the success reward the policy found no goal at
    all (docs/agents.md, "A critic and PPO's clip")."""
    if int(own.sum()) < 2:
        return logits.sum() * 0.0
    advantage = advantages[own].detach()
    advantage = advantage / (advantage.std() + 1e-8)
    taken = F.log_softmax(logits.float(), -1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)[own]
    ratio = torch.exp(taken - behaviour_logp[own])
    return -torch.minimum(ratio * advantage, ratio.clamp(1 - CLIP, 1 + CLIP) * advantage).mean()


class Critic(torch.nn.Module):
    """The value of a belief: the (discounted) return its step can expect, the baseline of
    the policy-gradient term. A state's own baseline, not the batch's mean: with the mean, a STOP
    (no step pays after it) looked worse than the walking of well-going episodes, and the term
    taught the policy not to stop (docs/agents.md, "Where nDTW goes"). It reads the belief
    detached, so its fit leaves the policy's features to the imitation loss."""

    def __init__(self, belief_size: int, hidden: int = 64) -> None:
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(belief_size, hidden), torch.nn.ReLU(),
                                       torch.nn.Linear(hidden, 1))

    def forward(self, belief: torch.Tensor) -> torch.Tensor:
        return self.net(belief.detach().float()).squeeze(-1)


def imitation_loss(logits: torch.Tensor, expert_actions: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Per-episode weighted mean cross-entropy, averaged over episodes (VLN-CE's reduction)."""
    steps, batch = expert_actions.shape
    ce = F.cross_entropy(logits.reshape(steps * batch, -1).float(), expert_actions.clamp(min=0).reshape(-1),
                         reduction="none").reshape(steps, batch)
    total = weights.sum(0)
    labelled = total > 0
    if not bool(labelled.any()):
        return logits.sum() * 0.0  # nothing to imitate in this batch: a zero that still backpropagates
    return ((weights * ce).sum(0)[labelled] / total[labelled]).mean()


PART_SIZE = 100  # episodes per file while collecting: memory holds one part's images, not a round's
PROBE_EPISODES = 8  # training episodes the language probe scores after every epoch


def language_probe(policy: Any, episodes: Sequence[Rollout], inflection_weight: float,
                   device: torch.device, pass_valid: bool) -> dict[str, float]:
    """Teacher-forced loss on the first training episodes with their own instructions and with each
    one's instruction swapped for the next episode's; the gap is how much the policy reads.

    Most expert steps can be imitated from vision and the previous action alone, so a policy can
    train well and evaluate fair while ignoring the instruction (the default run does: README,
    "The default run on this machine"). A gain near 0 says so after every epoch, long before an
    evaluation with ``policy.ablate_instruction=true`` would.
    """
    n = min(PROBE_EPISODES, len(episodes))
    if n < 2:
        return {}
    batch = Rollout.cat([episodes[i] for i in range(n)]).to(device)
    weights = inflection_weights(batch.expert_actions, batch.valid, inflection_weight)
    kwargs = {"valid": batch.valid} if pass_valid else {}
    swapped = batch.instructions[1:] + batch.instructions[:1]
    was_training = policy.training
    policy.eval()
    try:
        with torch.no_grad():
            own, other = (float(imitation_loss(
                policy.sequence(batch.obs, policy.encode_instruction(texts), batch.prev_actions(),
                                batch.not_done, **kwargs).logits, batch.expert_actions, weights))
                for texts in (batch.instructions, swapped))
    finally:
        policy.train(was_training)
    return {"language/loss_own": own, "language/loss_swapped": other, "language/gain": other - own}


def own_rounds(run_dir: str | Path) -> list[Path]:
    """This process's round folders (each rank of a distributed run has its own)."""
    suffix = f"_rank{distributed.rank()}" if distributed.world() > 1 else ""
    return sorted(p for p in (Path(run_dir) / DATA_DIR).glob(f"iter_*{suffix}")
                  if p.is_dir() and (suffix or "_rank" not in p.name))


def round_dir(run_dir: str | Path, iteration: int) -> Path:
    suffix = f"_rank{distributed.rank()}" if distributed.world() > 1 else ""
    return Path(run_dir) / DATA_DIR / f"iter_{iteration:03d}{suffix}"


class Aggregate(Sequence[Rollout]):
    """Episode files indexed as one dataset: a round's parts, DAgger's growing aggregate."""

    def __init__(self, parts: Sequence[Sequence[Rollout]] = ()) -> None:
        self.parts: list[Sequence[Rollout]] = []
        self.ends: list[int] = []
        for part in parts:
            self.add(part)

    def add(self, part: Sequence[Rollout]) -> None:
        self.parts.append(part)
        self.ends.append(len(self) + len(part))

    @property
    def infos(self) -> list[dict[str, Any]]:
        return [info for part in self.parts for info in part.infos]  # type: ignore[attr-defined]

    @property
    def lengths(self) -> list[int]:
        return [n for part in self.parts for n in part.lengths]  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return self.ends[-1] if self.ends else 0

    def __getitem__(self, index: int) -> Rollout:  # type: ignore[override]
        if not 0 <= index < len(self):
            raise IndexError(index)
        part = bisect.bisect_right(self.ends, index)
        return self.parts[part][index - (self.ends[part - 1] if part else 0)]


def load_round(run_dir: str | Path, iteration: int) -> Aggregate | None:
    """A round a previous run finished collecting, or None (a half-written one does not count)."""
    directory = round_dir(run_dir, iteration)
    done = directory / "complete.json"
    if not done.is_file():
        return None
    return Aggregate([EpisodeFile(directory / name) for name in json.loads(done.read_text())["parts"]])


def collect_dataset(ctx: TrainContext, cfg: Any, *, iteration: int, beta: float, num_episodes: int,
                    description: str, save: Callable[[], Any]) -> Aggregate:
    """The episodes of one collection round, from disk if a previous (killed) run completed it.

    Fresh envs and a generator seeded by (seed, iteration) make the round depend only on the
    policy's weights, so a resumed run collects exactly what the uninterrupted one did. Episodes
    are written in parts as they end (in the order the envs finish them, which is deterministic)
    and training reads them back from the files, in a fresh run as in a resumed one.

    A stop signal is heeded after the episode that is playing: ``save()`` checkpoints the
    trainer as it was before the round (nothing has trained since), and the resumed run collects
    the round again from its start, since a half-collected round is not kept.
    """
    stored = load_round(ctx.run_dir, iteration)
    if stored is not None:
        return stored
    directory = round_dir(ctx.run_dir, iteration)
    shutil.rmtree(directory, ignore_errors=True)  # what a run killed mid-round left
    policy = ctx.policy
    seed = int(ctx.seed) * 1000 + iteration
    # no more environments than episodes to play or to shard the split over
    split_size = len(ctx.benchmark.episodes(ctx.benchmark.train_split))
    num_envs = max(1, min(int(cfg.num_envs), num_episodes, split_size))
    envs = make_vector_env(ctx.benchmark, ctx.benchmark.train_split, num_envs, seed=seed,
                           shuffle=True, asynchronous=None if cfg.async_envs else False)
    generator = torch.Generator().manual_seed(seed)
    frozen = bool(getattr(policy, "visual_frozen", False))
    buffer: list[Rollout] = []
    names: list[str] = []

    def flush() -> None:
        names.append(f"part_{len(names):03d}.safetensors")
        save_episodes(directory / names[-1], buffer)
        buffer.clear()

    was_training = policy.training
    policy.eval()
    try:
        with progress(num_episodes, description) as bar:
            for _, _, episode in run_episodes(policy, envs, spread(num_episodes, envs.num_envs), beta=beta,
                                              generator=generator, seed=seed, detour=float(cfg.detour),
                                              detours=detours(int(cfg.detour_steps)),
                                              encode_obs=policy.encode_frames if frozen else None):
                if frozen:  # the frames the policy did not act on, encoded here in batches
                    cached = policy.cache_visual({k: v.to(ctx.device) for k, v in episode.obs.items()})
                    episode.obs = {k: v.cpu() for k, v in cached.items()}
                buffer.append(episode)
                bar.advance()
                if len(buffer) == PART_SIZE:
                    flush()
                preemption.check(save)
        if buffer:
            flush()
    finally:
        envs.close()
        policy.train(was_training)
    atomic_write_json(directory / "complete.json", {"parts": names, "episodes": num_episodes, "beta": beta})
    return Aggregate([EpisodeFile(directory / name) for name in names])


def detours(steps: int) -> list[list[int]]:
    """A turn either way, then ``steps`` MOVE_FORWARDs (the VLN action ids of ``vln.interfaces``)."""
    return [[turn] + [MOVE_FORWARD] * steps for turn in (TURN_LEFT, TURN_RIGHT)]


def check_config(cfg: Any) -> None:
    """At construction, so a bad value fails before minutes of collection."""
    if not 0.0 <= float(cfg.detour) <= 1.0 or int(cfg.detour_steps) < 1:
        raise UserError(f"trainer.detour must be in [0, 1] and trainer.detour_steps >= 1, got {cfg.detour} "
                        f"and {cfg.detour_steps}")
    if not float(cfg.stop_weight) > 0.0 or not math.isfinite(float(cfg.stop_weight)):
        raise UserError(f"trainer.stop_weight must be a finite number > 0, got {cfg.stop_weight}")


def episode_summary(episodes: Aggregate, prefix: str) -> dict[str, float]:
    """Mean final metrics of collected episodes (how well the acting mixture did)."""
    columns: dict[str, list[float]] = {}
    for info in episodes.infos:
        for key, value in info.get("metrics", {}).items():
            columns.setdefault(key, []).append(float(value))
    out = {f"{prefix}/{k}": float(np.mean(v)) for k, v in columns.items()}
    out[f"{prefix}/steps"] = float(np.mean(episodes.lengths))
    return out


BUCKET = 16  # batches per block whose episodes are sorted by length


def num_batches(num_episodes: int, batch_size: int) -> int:
    """How many batches ``length_buckets`` makes of ``num_episodes`` (a schedule's length)."""
    block = batch_size * BUCKET
    return (num_episodes // block) * BUCKET + math.ceil((num_episodes % block) / batch_size)


def length_buckets(rng: np.random.Generator, episodes: Sequence[Rollout],
                   batch_size: int) -> list[np.ndarray]:
    """A shuffled epoch in batches of episodes of similar length (VLN-CE's block shuffle).

    Batches are padded to their longest episode, so random batches waste a third of the compute
    on padding; sorting blocks of ``BUCKET`` batches by length and shuffling the batches keeps the
    order random while episodes in a batch are about as long as each other.
    """
    lengths = np.asarray(getattr(episodes, "lengths", None) or [ep.num_steps for ep in episodes])
    order = rng.permutation(len(lengths))
    block = batch_size * BUCKET
    batches = []
    for s in range(0, len(order), block):
        chunk = order[s:s + block]
        chunk = chunk[np.argsort(lengths[chunk], kind="stable")]
        batches += [chunk[i:i + batch_size] for i in range(0, len(chunk), batch_size)]
    return [batches[i] for i in rng.permutation(len(batches))]


def lr_scheduler(optimizer: torch.optim.Optimizer, name: str,
                 total_updates: int) -> torch.optim.lr_scheduler.LambdaLR | None:
    """``trainer.lr_schedule`` over a run of ``total_updates``: None for constant; with cosine the
    rate falls from ``lr`` to 0 by the last update (the default run's val_unseen SR rose on each of
    five seeds, its nDTW did not: docs/agents.md, "Averaged weights, a cosine schedule")."""
    if name == "constant":
        return None
    if name != "cosine":
        raise UserError(f"trainer.lr_schedule must be constant or cosine, got {name!r}")
    total = max(1, int(total_updates))
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step / total, 1.0))))


class Learner:
    """Optimizer, RNG, position and checkpoints of a supervised run over stored episodes."""

    def __init__(self, ctx: TrainContext, cfg: Any, name: str, total_updates: int) -> None:
        self.ctx, self.cfg, self.name = ctx, cfg, name
        self.device = torch.device(ctx.device)
        self.policy = ctx.policy.to(self.device)
        self.aux_tasks = {n: t.to(self.device) for n, t in ctx.aux_tasks.items()}
        self.rl_weight = float(cfg.get("rl_weight", 0.0))
        self.rl_gamma = float(cfg.get("rl_gamma", 1.0))
        self.stop_weight = float(cfg.stop_weight)
        # the action whose labels stop_weight weighs, if it is not 1
        self.stop_action = (stop_action(ctx.benchmark.action_names, f"trainer.stop_weight={self.stop_weight}")
                            if self.stop_weight != 1.0 else None)
        self.critic = Critic(int(self.policy.belief_size)).to(self.device) if self.rl_weight > 0 else None
        critics = [self.critic] if self.critic is not None else []
        self.optimizer = adam([self.policy, *self.aux_tasks.values(), *critics], float(cfg.lr), name)
        self.params = [p for group in self.optimizer.param_groups for p in group["params"]]
        self.scheduler = lr_scheduler(self.optimizer, str(cfg.lr_schedule), total_updates)
        self.model = distributed.wrap(self.policy)  # DDP over several processes, the policy over one
        self.aux_models = {n: distributed.wrap(t) for n, t in self.aux_tasks.items()}
        self.critic_model = distributed.wrap(self.critic) if self.critic is not None else None
        self.rng = np.random.default_rng(int(ctx.seed))
        self.epoch_rng: dict[str, Any] = self.rng.bit_generator.state  # what the epoch's shuffle came from
        self.step = 0
        self.position = {"iteration": 0, "epoch": 0, "batch": 0}  # the next update to run
        self.entropy_coef = fusion_entropy_coef(ctx.cfg)
        self._pass_valid = "valid" in inspect.signature(self.policy.sequence).parameters
        self.resume()

    # -- checkpoints ------------------------------------------------------------------------------

    def resume(self) -> None:
        latest = self.ctx.checkpoints.latest() if bool(self.ctx.cfg.get("resume", False)) else None
        if latest is None:  # a fresh run never reuses another run's episodes
            for old in own_rounds(self.ctx.run_dir):
                shutil.rmtree(old, ignore_errors=True)
            return
        state = self.ctx.checkpoints.load(latest)
        load_weights(self.policy, state["policy"], latest)
        for n, task in self.aux_tasks.items():
            load_weights(task, state["aux"][n], latest)
        if self.critic is not None:
            load_weights(self.critic, state["critic"], latest)
        self.optimizer.load_state_dict(state["optimizer"])
        if self.scheduler is not None:
            self.scheduler.load_state_dict(state["scheduler"])
        trainer = state["trainer"]
        if trainer.get("name") != self.name:
            raise UserError(f"resume: the checkpoint {latest} was written by trainer {trainer.get('name')}, "
                            f"not {self.name}")
        self.step = int(trainer["step"])
        self.position = {k: int(trainer[k]) for k in ("iteration", "epoch", "batch")}
        torch.set_rng_state(state["rng"]["torch"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        self.epoch_rng = state["rng"]["numpy_epoch"]
        np.random.set_state(tuple(state["rng"]["numpy_global"]))

    def save(self) -> Path:
        return self.ctx.checkpoints.save(self.step, {
            "policy": self.policy.state_dict(),
            "aux": {n: t.state_dict() for n, t in self.aux_tasks.items()},
            **({"critic": self.critic.state_dict()} if self.critic is not None else {}),
            "optimizer": self.optimizer.state_dict(),
            **({"scheduler": self.scheduler.state_dict()} if self.scheduler is not None else {}),
            "trainer": {"name": self.name, "step": self.step, **self.position},
            "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state,
                    "numpy_epoch": self.epoch_rng, "numpy_global": list(np.random.get_state())},
        })

    # -- one update -------------------------------------------------------------------------------

    def update(self, batch: Rollout) -> dict[str, float]:
        policy, model = self.policy, self.model
        policy.train()
        instruction = model.encode_instruction(batch.instructions)
        kwargs = {"valid": batch.valid} if self._pass_valid else {}
        out = model.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done, **kwargs)
        weights = inflection_weights(batch.expert_actions, batch.valid, float(self.cfg.inflection_weight))
        if self.stop_action is not None:
            weights = weights * stop_weights(batch.expert_actions, self.stop_action, self.stop_weight)
        task_loss = imitation_loss(out.logits, batch.expert_actions, weights)
        total = task_loss
        logs = {"loss/task": float(task_loss.detach())}
        extras: dict[str, Any] = {}
        if "geodesic_distance" in batch.extras:
            extras["progress_target"] = progress_target(batch.extras["geodesic_distance"], batch.not_done)
        if "progress" in out.extras and "progress_target" in extras:
            travelled = 1.0 - extras["progress_target"]
            real = batch.valid & torch.isfinite(travelled)
            pm = F.mse_loss(out.extras["progress"][real], travelled[real].to(out.extras["progress"].dtype))
            total = total + float(policy.progress_monitor_alpha) * pm
            logs["loss/progress_monitor"] = float(pm.detach())
        aux_total, aux_logs = aux_objective(self.aux_models, out, actions=batch.actions,
                                            not_done=batch.not_done, valid=batch.valid, extras=extras,
                                            fusion_entropy_coef=self.entropy_coef)
        total = total + aux_total
        logs.update(aux_logs)
        for name, loss in policy.supervised_losses(out.extras, batch.obs, batch.valid).items():
            total = total + loss
            logs[f"loss/{name}"] = float(loss.detach())
        if self.critic_model is not None:  # fitted from round 0 on; the term needs the policy's own steps
            returns = returns_to_go(batch.rewards, batch.valid, self.rl_gamma)
            value = self.critic_model(out.belief)
            critic_loss = F.mse_loss(value[batch.valid], returns[batch.valid].float())
            total = total + critic_loss
            logs["loss/critic"] = float(critic_loss.detach())
            own = (batch.extras["own"] > 0) & batch.valid  # every collected episode marks its own steps
            if bool(own.any()):
                advantages = returns - value
                pg = policy_gradient_loss(out.logits, batch.actions, advantages, batch.extras["logp"], own)
                total = total + self.rl_weight * pg
                logs["loss/policy_gradient"] = float(pg.detach())
        if not bool(torch.isfinite(total)):
            latest = self.ctx.checkpoints.latest()
            where = f"iteration {self.position['iteration']}, epoch {self.position['epoch']}"
            kept = latest if latest is not None else "none"
            raise UserError(f"trainer={self.name}: non-finite loss ({float(total.detach())}) at update "
                            f"{self.step + 1} ({where}); last good checkpoint: {kept}")
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if float(self.cfg.grad_clip) > 0:
            norm = torch.nn.utils.clip_grad_norm_(self.params, float(self.cfg.grad_clip))
            logs["grad_norm"] = float(norm)
        self.optimizer.step()
        logs["lr"] = float(self.optimizer.param_groups[0]["lr"])
        if self.scheduler is not None:
            self.scheduler.step()
        logs["loss/total"] = float(total.detach())
        return logs

    def pretrain_room_head(self, episodes: Sequence[Rollout]) -> None:
        """Fit the policy's room head alone first (``room_head.pretrain``), in a run's first round
        only: a resumed run has it in its weights, or starts it again from the same state."""
        updates = int(self.cfg.get("room_head_pretrain", 0))
        if (updates <= 0 or getattr(self.policy, "room_head", None) is None
                or self.position != {"iteration": 0, "epoch": 0, "batch": 0}):
            return
        if "room_types" not in episodes[0].obs:
            raise UserError("trainer.room_head_pretrain: the training episodes carry no room labels "
                            "(env.room_labels=0); set trainer.room_head_pretrain=0 or policy.room_head=false")
        from vln.plugins.policies.room_head import pretrain

        self.policy.train()
        with progress(updates, f"{self.name}: room head pretraining") as bar:
            loss = pretrain(self.policy, episodes, self.optimizer, updates=updates, frames=64,
                            seed=int(self.ctx.seed), bar=bar, sync=distributed.world() > 1)
        self.ctx.logger.log_metrics(self.step, {"pretrain/room_head": loss})

    def train_epochs(self, episodes: Sequence[Rollout], *, iteration: int, start_epoch: int, epochs: int,
                     extra_logs: dict[str, float] | None = None) -> None:
        """Epochs ``start_epoch..epochs-1`` of this iteration over ``episodes``, a checkpoint after each.

        A run resumed in the middle of an epoch redraws that epoch's shuffle from the saved state
        and skips the batches it had already trained on.
        """
        batch_size = int(self.cfg.batch_size)
        if batch_size < 1:
            raise UserError(f"trainer.batch_size must be >= 1, got {batch_size}")
        for epoch in range(start_epoch, epochs):
            skip = 0
            if (self.position["iteration"], self.position["epoch"]) == (iteration, epoch):
                skip = self.position["batch"]
                if skip:
                    self.rng.bit_generator.state = self.epoch_rng
            self.epoch_rng = self.rng.bit_generator.state
            batches = length_buckets(self.rng, episodes, batch_size)
            desc = f"{self.name} it {iteration} epoch {epoch + 1}/{epochs}"
            with progress(len(batches), desc) as bar:
                bar.advance(skip)
                for index in range(skip, len(batches)):
                    batch = Rollout.cat([episodes[i] for i in batches[index]]).to(self.device)
                    logs = self.update(batch)
                    self.step += 1
                    self.position = {"iteration": iteration, "epoch": epoch, "batch": index + 1}
                    logs.update({"train/iteration": float(iteration), "train/epoch": float(epoch)})
                    if extra_logs:
                        logs.update(extra_logs)
                        extra_logs = None  # once per round: the first update after the collection
                    self.ctx.logger.log_metrics(self.step, logs)
                    bar.advance()
                    bar.set(loss=logs["loss/total"])
                    preemption.check(self.save)
            probe = language_probe(self.policy, episodes, float(self.cfg.inflection_weight), self.device,
                                   self._pass_valid)
            if probe:
                self.ctx.logger.log_metrics(self.step, probe)
            self.position = {"iteration": iteration, "epoch": epoch + 1, "batch": 0}
            self.save()

    def finish(self) -> None:
        """Training is over: the stored episodes are no longer needed (unless ``keep_data``)."""
        if not bool(self.cfg.get("keep_data", False)):
            for old in own_rounds(self.ctx.run_dir):
                shutil.rmtree(old, ignore_errors=True)
            with contextlib.suppress(OSError):  # other ranks' rounds may still be there
                (Path(self.ctx.run_dir) / DATA_DIR).rmdir()


class ImitationTrainer:
    def __init__(self, cfg: Any) -> None:
        check_config(cfg)
        self.cfg = cfg

    def fit(self, ctx: TrainContext) -> None:
        cfg = self.cfg
        count = int(cfg.num_episodes) or len(ctx.benchmark.episodes(ctx.benchmark.train_split))
        learner = Learner(ctx, cfg, "imitation", int(cfg.epochs) * num_batches(count, int(cfg.batch_size)))
        if learner.position["epoch"] >= int(cfg.epochs):
            return
        episodes = collect_dataset(ctx, cfg, iteration=0, beta=1.0, num_episodes=count,
                                   description="teacher forcing: expert episodes", save=learner.save)
        learner.pretrain_room_head(episodes)
        learner.train_epochs(episodes, iteration=0, start_epoch=learner.position["epoch"],
                             epochs=int(cfg.epochs), extra_logs=episode_summary(episodes, "collect"))
        learner.finish()


def factory(cfg: Any, **_: Any) -> ImitationTrainer:
    return ImitationTrainer(cfg)
