"""SUPERVISED (Misra et al. 2017): maximise the log-likelihood of the demonstrations' actions.

Every epoch plays ``episodes_per_epoch`` training episodes with the expert's actions (the
environment's ``expert_action``, through the oracle baseline, so no forward pass of the learner is
spent on acting), cuts them into minibatches of about ``batch_size`` steps (whole episodes, so
recurrent VLN policies train on them too; with ``step_minibatches`` a Markov policy without aux
tasks gets ``batch_size`` steps mixed across the ``collect_episodes`` demonstrations instead, as
Misra's replay sampling) and takes one Adam step per minibatch on the mean cross-entropy against
the expert's action at every step (+ Σ loss_factor · aux loss; ``stop_weight`` on STOP steps). Episodes are
replayed rather than stored: a stack of five 120 x 120 images per step makes a stored epoch of the
blocks corpus tens of gigabytes, and re-rendering costs far less than the CNN.

The model is selected on the benchmark's first evaluation split by its selection metric
(``table_metrics[0]``: the blocks distance error, lower is better) after every epoch; the best
weights are checkpointed as ``best`` and are what the policy holds when ``fit`` returns, so the
experiment's final evaluation scores the selected model. A checkpoint after every epoch (weights,
optimizer, position, best score, RNG states) lets ``resume=true`` continue exactly.

This file also holds what the other RL-section trainers (bandit, reinforce, dqn) share: ``Run``
(optimizer, checkpoints, selection, logging), ``grouped`` (episodes into minibatches of steps),
``clip_per_tensor`` (Misra's gradient clipping) and ``supervised_epoch`` (their initialisation).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from vln import preemption
from vln.checkpoints import load_weights
from vln.errors import UserError
from vln.evaluation import evaluate
from vln.interfaces import TrainContext, stop_action
from vln.metrics import LOWER_IS_BETTER
from vln.plugins.auxtasks import fusion_entropy_coef
from vln.plugins.auxtasks.objective import aux_objective
from vln.plugins.auxtasks.progress import progress_target
from vln.plugins.trainers.optimizer import adam
from vln.progress import progress
from vln.rollout import MISSING_EXPERT, Rollout, collect, make_vector_env

BEST = "best"


def grouped(episodes: Sequence[Rollout], steps: int) -> list[Rollout]:
    """Consecutive episodes as minibatches of at least ``steps`` steps (the last may hold fewer)."""
    batches: list[Rollout] = []
    group: list[Rollout] = []
    count = 0
    for episode in episodes:
        group.append(episode)
        count += episode.num_steps
        if count >= steps:
            batches.append(Rollout.cat(group))
            group, count = [], 0
    if group:
        batches.append(Rollout.cat(group))
    return batches


def step_minibatches(rollout: Rollout, steps: int, rng: np.random.Generator) -> list[Tensor]:
    """The rollout's valid steps shuffled across all its episodes and cut into minibatches of
    ``steps`` (the last may hold fewer), each step in exactly one; a minibatch is a 1-d tensor of
    flat indices into the rollout's (T, B) steps, which ``StepBatch.gather`` turns into inputs.

    Misra's agent samples its supervised minibatches of 32 frames from a replay memory of recent
    demonstrations, i.e. from ~30 instructions at once; whole-episode minibatches (``grouped``,
    what recurrent policies need) hold two or three, which makes the text and block gradients of
    each update far noisier."""
    flat = rollout.valid.reshape(-1).nonzero(as_tuple=True)[0]
    order = flat[torch.from_numpy(rng.permutation(len(flat)))]
    return [order[start : start + steps] for start in range(0, len(order), steps)]


@dataclasses.dataclass
class StepBatch:
    """Single steps of a Markov policy gathered from a rollout: what one mixed-step update reads.

    Gathering the steps (rather than running ``policy.sequence`` over the whole rollout with
    ``valid`` narrowed) lets the LSTM encode each instruction of the minibatch once, only the
    ~20 episodes its 32 steps come from instead of all ``collect_episodes``, and copies the images
    with ``index_select`` (for uint8 stacks ~15x faster than advanced indexing): the update is
    the same function of the same steps (benchmarks/README.md, Blocks world)."""

    obs: dict[str, Tensor]
    texts: list[str]  # the distinct instructions of the steps' episodes
    text_index: Tensor  # (N,) step -> its instruction in ``texts``
    prev_actions: Tensor
    not_done: Tensor
    expert_actions: Tensor

    @classmethod
    def gather(cls, rollout: Rollout, index: Tensor, prev_actions: Tensor) -> StepBatch:
        """Steps ``index`` (flat into (T, B)); ``prev_actions`` is ``rollout.prev_actions()``,
        computed once per rollout by the caller."""
        episodes = rollout.num_episodes
        columns, text_index = torch.unique(index % episodes, return_inverse=True)
        obs = {k: v.flatten(0, 1).index_select(0, index) for k, v in rollout.obs.items()}
        return cls(
            obs=obs,
            texts=[rollout.instructions[c] for c in columns.tolist()],
            text_index=text_index,
            prev_actions=prev_actions.reshape(-1)[index],
            not_done=rollout.not_done.reshape(-1)[index],
            expert_actions=rollout.expert_actions.reshape(-1)[index],
        )

    def to(self, device: torch.device) -> StepBatch:
        return dataclasses.replace(
            self,
            obs={k: v.to(device) for k, v in self.obs.items()},
            text_index=self.text_index.to(device),
            prev_actions=self.prev_actions.to(device),
            not_done=self.not_done.to(device),
            expert_actions=self.expert_actions.to(device),
        )

    def forward(self, policy: Any) -> Any:
        """``policy.step`` on the steps, each with its episode's instruction encoding."""
        features, mask = policy.encode_instruction(self.texts)
        state = policy.initial_state(len(self.text_index))
        return policy.step(
            self.obs,
            (features[self.text_index], mask[self.text_index]),
            state,
            self.prev_actions,
            self.not_done,
        )


def clip_per_tensor(params: Sequence[Tensor], max_norm: float) -> float:
    """Clip each gradient tensor to ``max_norm`` on its own (TF's clip_by_norm per variable, as
    Misra's agent does); returns the largest norm seen, for the logs."""
    largest = 0.0
    for p in params:
        if p.grad is not None:
            largest = max(largest, float(torch.nn.utils.clip_grad_norm_([p], max_norm)))
    return largest


def entropy(out: Any) -> Tensor:
    """(T, B) entropy of the action distribution; for Misra's factored heads H(p_b) + H(p_d), the
    regulariser of the original RL trainers."""
    if "block_log_probs" in out.extras:
        terms = [out.extras["block_log_probs"], out.extras["direction_log_probs"]]
    else:
        terms = [F.log_softmax(out.logits.float(), -1)]
    return sum(-(lp.exp() * lp).sum(-1) for lp in terms)


def masked_mean(values: Tensor, mask: Tensor) -> Tensor:
    weight = mask.float()
    return (values * weight).sum() / weight.sum().clamp(min=1.0)


class Run:
    """Optimizer, checkpoints, model selection and logging shared by the RL-section trainers.

    ``position`` is a small dict the trainer advances (epoch, phase, ...); it and ``best`` go into
    every checkpoint, so a resumed run picks up at the epoch after the last one saved.
    """

    def __init__(self, ctx: TrainContext, cfg: Any, name: str, lr: float) -> None:
        self.ctx, self.cfg, self.name = ctx, cfg, name
        self.device = torch.device(ctx.device)
        self.policy = ctx.policy.to(self.device)
        self.aux_tasks = {n: t.to(self.device) for n, t in ctx.aux_tasks.items()}
        self.set_lr(lr)
        self.params = [p for group in self.optimizer.param_groups for p in group["params"]]
        self.rng = np.random.default_rng(int(ctx.seed))  # minibatch order; checkpointed
        self.step = 0
        self.position: dict[str, Any] = {"epoch": 0}
        self.best: float | None = None
        metric = ctx.benchmark.table_metrics[0]
        self.metric, self.lower_is_better = metric, metric in LOWER_IS_BETTER
        splits = list(ctx.benchmark.eval_splits)
        self.select_split = str(cfg.select_split) if cfg.select_split else splits[0]
        self.entropy_coef = fusion_entropy_coef(ctx.cfg)
        self.pass_valid = "valid" in inspect.signature(self.policy.sequence).parameters

    def set_lr(self, lr: float) -> None:
        """A fresh Adam at ``lr`` (Misra's RL phase after the supervised start uses its own)."""
        self.optimizer = adam([self.policy, *self.aux_tasks.values()], lr, self.name)

    # -- checkpoints ------------------------------------------------------------------------------

    def resume(self) -> bool:
        latest = self.ctx.checkpoints.latest() if bool(self.ctx.cfg.get("resume", False)) else None
        if latest is None:
            return False
        state = self.ctx.checkpoints.load(latest)
        trainer = state["trainer"]
        if trainer.get("name") != self.name:
            raise UserError(
                f"resume: checkpoint {latest} was written by trainer {trainer.get('name')}, not {self.name}"
            )
        load_weights(self.policy, state["policy"], latest)
        for n, task in self.aux_tasks.items():
            load_weights(task, state["aux"][n], latest)
        self.set_lr(float(trainer["lr"]))
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = int(trainer["step"])
        self.position = dict(trainer["position"])
        self.best = trainer["best"]
        torch.set_rng_state(state["rng"]["torch"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        if self.position.pop("selecting", False):  # stopped during a selection pass: do it again
            self.finish_epoch(self.position)
        return True

    def _state(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "aux": {n: t.state_dict() for n, t in self.aux_tasks.items()},
            "optimizer": self.optimizer.state_dict(),
            "trainer": {
                "name": self.name,
                "step": self.step,
                "position": dict(self.position),
                "best": self.best,
                "lr": float(self.optimizer.param_groups[0]["lr"]),
            },
            "rng": {"torch": torch.get_rng_state(), "numpy": self.rng.bit_generator.state},
        }

    def save(self) -> Any:
        return self.ctx.checkpoints.save(self.step, self._state())

    # -- losses and updates -----------------------------------------------------------------------

    def forward(self, batch: Rollout, needed: Tensor | None = None) -> Any:
        """``policy.sequence`` over a batch; ``needed`` (T, B) narrows what a Markov policy computes."""
        instruction = self.policy.encode_instruction(batch.instructions)
        kwargs = {}
        if self.pass_valid:
            markov = bool(getattr(self.policy, "markov", False))
            kwargs["valid"] = needed if needed is not None and markov and not self.aux_tasks else batch.valid
        return self.policy.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done, **kwargs)

    def aux(self, out: Any, batch: Rollout) -> tuple[Tensor, dict[str, float]]:
        extras: dict[str, Any] = {}
        if "geodesic_distance" in batch.extras:
            extras["progress_target"] = progress_target(batch.extras["geodesic_distance"], batch.not_done)
        return aux_objective(
            self.aux_tasks,
            out,
            actions=batch.actions,
            not_done=batch.not_done,
            valid=batch.valid,
            extras=extras,
            fusion_entropy_coef=self.entropy_coef,
        )

    def update(
        self, task_loss: Tensor, out: Any, batch: Rollout | None, logs: dict[str, float]
    ) -> dict[str, float]:
        """One Adam step on ``task_loss`` + the aux losses on ``batch`` (None: flat steps of a run
        without aux tasks, which have nothing to add)."""
        if batch is None and self.aux_tasks:
            raise UserError(f"trainer={self.name}: aux tasks need whole episodes, not mixed steps")
        aux_total, aux_logs = self.aux(out, batch) if batch is not None else (task_loss.new_zeros(()), {})
        total = task_loss + aux_total
        if not bool(torch.isfinite(total)):
            raise UserError(
                f"trainer={self.name}: non-finite loss ({float(total)}) at update "
                f"{self.step + 1} (epoch {self.position['epoch']}); last checkpoint: "
                f"{self.ctx.checkpoints.latest()}"
            )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if float(self.cfg.grad_clip) > 0:
            logs["grad_norm"] = clip_per_tensor(self.params, float(self.cfg.grad_clip))
        self.optimizer.step()
        self.step += 1
        logs.update(aux_logs)
        logs.update({"loss/task": float(task_loss.detach()), "loss/total": float(total.detach())})
        self.ctx.logger.log_metrics(self.step, logs)
        preemption.check(self.save)  # a stop signal: checkpoint here (the epoch restarts on resume)
        return logs

    # -- episodes ---------------------------------------------------------------------------------

    def envs(self, tag: int) -> Any:
        """Fresh training envs whose shuffled order depends only on the seed and ``tag``."""
        return make_vector_env(
            self.ctx.benchmark,
            self.ctx.benchmark.train_split,
            int(self.cfg.num_envs),
            seed=int(self.ctx.seed) * 100_003 + tag,
            shuffle=True,
        )

    def episodes_per_epoch(self) -> int:
        count = int(self.cfg.episodes_per_epoch)
        return count if count > 0 else len(self.ctx.benchmark.episodes(self.ctx.benchmark.train_split))

    # -- model selection --------------------------------------------------------------------------

    def finish_epoch(self, position: dict[str, Any]) -> None:
        """Select, then checkpoint ``position``, where the run goes on.

        The selection pass plays up to a few hundred episodes (half a minute on the blocks), too
        long to wait out a cluster's grace period. A stop signal during it checkpoints ``position``
        marked ``selecting``; the resumed run selects again (greedy and seeded, so with the same
        score) before it goes on.
        """
        self.position = {**position, "selecting": True}
        self._select()
        self.position = dict(position)
        self.save()

    def _select(self) -> None:
        """Score the policy on the selection split; keep its weights as ``best`` when it improves."""
        limit = int(self.cfg.select_episodes) or None
        aggregate, _ = evaluate(
            self.policy,
            self.ctx.benchmark,
            self.select_split,
            num_envs=1,
            deterministic=True,
            max_episodes=limit,
            seed=int(self.ctx.seed),
            stop_checks=len(self.ctx.benchmark.episodes(self.select_split)),
            save=self.save,
        )
        score = float(aggregate[self.metric])
        better = self.best is None or (score < self.best if self.lower_is_better else score > self.best)
        if better:
            self.best = score
            self.ctx.checkpoints.save(self.step, self._state(), tag=BEST)
        logs = {f"select/{self.select_split}/{k}": v for k, v in aggregate.items()}
        self.ctx.logger.log_metrics(self.step, logs | {"select/best": float(self.best)})

    def restore_best(self) -> None:
        """Leave the selected weights in the policy: they are what the experiment evaluates."""
        path = self.ctx.checkpoints.dir / BEST
        if path.is_dir():
            load_weights(self.policy, self.ctx.checkpoints.load(path)["policy"], path)


def imitation_loss(
    out: Any, batch: Rollout | StepBatch, *, stop: int | None = None, stop_weight: float = 1.0
) -> Tensor:
    """Mean cross-entropy against the expert's action over every labelled step (of a rollout, or
    of a ``StepBatch``'s flat steps). With Misra's heads -log pi(expert) = -log p_b - log p_d; on
    STOP only the direction head is trained, as pi(STOP) does not depend on a block.

    ``stop_weight`` multiplies the term of every step whose expert action is ``stop`` (the mean
    still divides by the number of labelled steps, so move steps keep their gradient scale). A
    demonstration has one STOP among ~14 steps; weighting it shifts the learnt STOP logit by about
    log(stop_weight), which a short training run needs for the free-running policy to stop at all
    (see the README's Blocks section). 1.0 is the paper's loss."""
    expert = batch.expert_actions
    labelled = expert != MISSING_EXPERT
    if isinstance(batch, Rollout):
        labelled = labelled & batch.valid
    logits = out.logits.reshape(-1, out.logits.shape[-1]).float()
    ce = F.cross_entropy(logits, expert.clamp(min=0).reshape(-1), reduction="none").view_as(labelled)
    if stop is not None and stop_weight != 1.0:
        ce = torch.where(expert == stop, ce * float(stop_weight), ce)
    return masked_mean(ce, labelled)


def supervised_epoch(run: Run, *, tag: int, episodes: int, description: str) -> dict[str, float]:
    """One pass of teacher-forced demonstrations; returns the epoch's mean loss for the logs."""
    from vln.plugins.policies.baselines import OraclePolicy

    benchmark = run.ctx.benchmark
    names = list(benchmark.action_names)
    stop = stop_action(names, "trainer=supervised")
    teacher = OraclePolicy(len(names), stop)
    stop_weight = float(run.cfg.stop_weight)
    # steps of a Markov policy (no recurrent state, no aux task reading whole episodes) may be mixed
    by_step = (
        bool(run.cfg.step_minibatches)
        and run.pass_valid
        and bool(getattr(run.policy, "markov", False))
        and not run.aux_tasks
    )
    envs = run.envs(tag)
    chunk = int(run.cfg.collect_episodes)
    losses: list[float] = []
    try:
        with progress(episodes, description) as bar:
            done = 0
            while done < episodes:
                n = min(chunk, episodes - done)
                rollout = collect(teacher, envs, n, deterministic=True)
                batches: list[Rollout | StepBatch]
                if by_step:
                    prev = rollout.prev_actions()
                    batches = [
                        StepBatch.gather(rollout, index, prev)
                        for index in step_minibatches(rollout, int(run.cfg.batch_size), run.rng)
                    ]
                else:
                    order = run.rng.permutation(n)
                    parts = rollout.split()
                    batches = grouped([parts[i] for i in order], int(run.cfg.batch_size))
                for batch in batches:
                    batch = batch.to(run.device)
                    run.policy.train()
                    if isinstance(batch, StepBatch):
                        out, seen = batch.forward(run.policy), None
                    else:
                        out, seen = run.forward(batch), batch
                    loss = imitation_loss(out, batch, stop=stop, stop_weight=stop_weight)
                    logs = run.update(loss, out, seen, {"train/epoch": float(tag)})
                    losses.append(logs["loss/task"])
                    bar.set(loss=logs["loss/task"])
                done += n
                bar.advance(n)
    finally:
        envs.close()
    return {"train/loss": float(np.mean(losses)) if losses else float("nan")}


class SupervisedTrainer:
    def __init__(self, cfg: Any) -> None:
        if int(cfg.epochs) < 0 or int(cfg.batch_size) < 1 or int(cfg.collect_episodes) < 1:
            raise UserError("trainer: epochs must be >= 0, batch_size and collect_episodes >= 1")
        self.cfg = cfg

    def fit(self, ctx: TrainContext) -> None:
        run = Run(ctx, self.cfg, "supervised", float(self.cfg.lr))
        run.resume()
        for epoch in range(int(run.position["epoch"]), int(self.cfg.epochs)):
            logs = supervised_epoch(
                run,
                tag=epoch,
                episodes=run.episodes_per_epoch(),
                description=f"supervised epoch {epoch + 1}/{self.cfg.epochs}",
            )
            ctx.logger.log_metrics(run.step, logs | {"train/epoch": float(epoch)})
            run.finish_epoch({"epoch": epoch + 1})
        run.restore_best()


def factory(cfg: Any, **_: Any) -> SupervisedTrainer:
    return SupervisedTrainer(cfg)
