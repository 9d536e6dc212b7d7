"""Deep Q-learning (Mnih et al. 2015) as Misra et al. (2017) run it on the blocks.

The policy's logits are read as Q-values (for Misra's agent: ``policy.head=q``, a linear 120 -> 81
on its hidden layer). It acts ε-greedily, ε falling linearly from 1 to 0.1 over the first 100,000
environment steps; every step goes into a replay memory of the last 2,000 transitions. After each
collected episode, ``updates_per_episode`` minibatches of 32 transitions are drawn with Misra's
prioritised sweeping (a fraction ρ = 0.5 from transitions whose reward is >= 0, the rest uniformly)
and the squared TD error to y = r + γ max_a' Q_target(s', a') (y = r at an episode's last step;
γ = 1, the paper's) is minimised with Adam (2.5e-4, each gradient tensor clipped to 5). The target
network is a copy synchronised at the start of every epoch. The reward is the env's shaped one.

Transitions are kept inside their episodes (the replay holds whole episodes, the oldest dropped
once more than 2,000 transitions are held), so a recurrent VLN policy can be trained too: it is run
over the episodes that hold the sampled steps; a Markov policy (Misra's) computes just the sampled
steps and their successors. Model selection, checkpoints and resume: ``supervised.Run``; the
replay is not checkpointed, a resumed run refills it.
"""

from __future__ import annotations

import copy
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from vln.errors import UserError
from vln.interfaces import PolicyOutput, TrainContext
from vln.plugins.trainers.supervised import Run
from vln.progress import progress
from vln.rollout import Rollout, collect


class EpsilonGreedy(nn.Module):
    """Acts ε-greedily on a Q-network's values: its logits are log of the ε-greedy probabilities,
    so the rollout's sampling draws the ε-greedy action."""

    def __init__(self, q: nn.Module, epsilon: float) -> None:
        super().__init__()
        self.q, self.epsilon = q, float(epsilon)
        self.uses_expert = bool(getattr(q, "uses_expert", False))

    def encode_instruction(self, texts: Sequence[str]) -> Any:
        return self.q.encode_instruction(texts)

    def initial_state(self, batch_size: int) -> Any:
        return self.q.initial_state(batch_size)

    def step(self, obs: dict[str, Tensor], instruction: Any, state: Any, prev_action: Tensor,
             not_done: Tensor) -> PolicyOutput:
        out = self.q.step(obs, instruction, state, prev_action, not_done)
        actions = out.logits.shape[-1]
        probs = torch.full_like(out.logits, self.epsilon / actions)
        probs.scatter_add_(-1, out.logits.argmax(-1, keepdim=True),
                           torch.full_like(probs[..., :1], 1.0 - self.epsilon))
        return out._replace(logits=probs.log())


def epsilon_at(step: int, start: float, end: float, steps: int) -> float:
    if steps <= 0:
        return end
    return start + (end - start) * min(step / steps, 1.0)


class Replay:
    """The last ``capacity`` transitions, kept as whole episodes."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.episodes: deque[Rollout] = deque()
        self.size = 0

    def add(self, episode: Rollout) -> None:
        self.episodes.append(episode)
        self.size += episode.num_steps
        while self.size > self.capacity and len(self.episodes) > 1:
            self.size -= self.episodes.popleft().num_steps

    def sample(self, rng: np.random.Generator, batch: int, rho: float,
               min_reward: float) -> list[tuple[int, int]]:
        """Prioritised sweeping: ``rho · batch`` of (episode, step) from rewards >= ``min_reward``,
        the rest uniformly from everything held."""
        every = [(e, t) for e, ep in enumerate(self.episodes) for t in range(ep.num_steps)]
        positive = [(e, t) for e, t in every if float(self.episodes[e].rewards[t, 0]) >= min_reward]
        chosen = rng.choice(len(positive), min(int(rho * batch), len(positive)), replace=False)
        picks = [positive[i] for i in chosen]
        rest = min(batch - len(picks), len(every))
        return picks + [every[i] for i in rng.choice(len(every), rest, replace=False)]


class DQNTrainer:
    name = "dqn"

    def __init__(self, cfg: Any) -> None:
        if int(cfg.replay_size) < int(cfg.batch_size) or int(cfg.batch_size) < 1:
            raise UserError("trainer=dqn: replay_size must be >= batch_size >= 1")
        self.cfg = cfg

    def fit(self, ctx: TrainContext) -> None:
        cfg = self.cfg
        if getattr(ctx.policy, "head", None) == "factored":
            raise UserError("trainer=dqn reads the policy's logits as Q-values: use policy.head=q "
                            "(Misra's factored heads give log-probabilities, which cannot exceed 0)")
        run = Run(ctx, cfg, self.name, float(cfg.lr))
        if not run.resume():
            run.position = {"epoch": 0, "env_steps": 0}
        replay = Replay(int(cfg.replay_size))
        for epoch in range(int(run.position["epoch"]), int(cfg.epochs)):
            target = copy.deepcopy(run.policy).eval()  # synchronised once per epoch
            for p in target.parameters():
                p.requires_grad_(False)
            ctx.logger.log_metrics(run.step, self.epoch(run, target, replay, epoch))
            run.finish_epoch({"epoch": epoch + 1, "env_steps": run.position["env_steps"]})
        run.restore_best()

    def epoch(self, run: Run, target: nn.Module, replay: Replay, epoch: int) -> dict[str, float]:
        cfg = self.cfg
        total = run.episodes_per_epoch()
        envs = run.envs(epoch)
        seed = int(run.ctx.seed) * 100_003 + epoch
        generator = torch.Generator().manual_seed(seed)
        rng = np.random.default_rng(seed)
        returns: list[float] = []
        try:
            with progress(total, f"dqn epoch {epoch + 1}/{cfg.epochs}") as bar:
                done = 0
                while done < total:
                    n = min(int(cfg.collect_episodes), total - done)
                    eps = epsilon_at(int(run.position["env_steps"]), float(cfg.epsilon_start),
                                     float(cfg.epsilon_end), int(cfg.epsilon_steps))
                    rollout = collect(EpsilonGreedy(run.policy, eps), envs, n, generator=generator)
                    run.position["env_steps"] += int(rollout.valid.sum())
                    returns += rollout.rewards.sum(0).tolist()
                    for episode in rollout.split():
                        replay.add(episode)
                    for _ in range(int(round(float(cfg.updates_per_episode) * n))):
                        logs = self.update(run, target, replay, rng)
                        bar.set(loss=logs["loss/task"], epsilon=eps)
                    done += n
                    bar.advance(n)
        finally:
            envs.close()
        return {"train/return": float(np.mean(returns)), "train/epsilon": eps, "train/epoch": float(epoch)}

    def update(self, run: Run, target: nn.Module, replay: Replay,
               rng: np.random.Generator) -> dict[str, float]:
        cfg = self.cfg
        picks = replay.sample(rng, int(cfg.batch_size), float(cfg.rho), float(cfg.min_reward))
        held = sorted({e for e, _ in picks})
        column = {e: b for b, e in enumerate(held)}
        batch = Rollout.cat([replay.episodes[e] for e in held]).to(run.device)
        t = torch.tensor([s for _, s in picks], device=run.device)
        b = torch.tensor([column[e] for e, _ in picks], device=run.device)
        lengths = batch.valid.sum(0)
        last = t == lengths[b] - 1
        needed = torch.zeros_like(batch.valid)
        needed[t, b] = True
        needed[(t + 1).clamp(max=batch.num_steps - 1)[~last], b[~last]] = True
        run.policy.train()
        out = run.forward(batch, needed)
        q = out.logits[t, b].float().gather(-1, batch.actions[t, b].unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            instruction = target.encode_instruction(batch.instructions)
            kwargs = {}
            if run.pass_valid:
                kwargs["valid"] = needed if getattr(target, "markov", False) else batch.valid
            nxt = target.sequence(batch.obs, instruction, batch.prev_actions(), batch.not_done,
                                  **kwargs).logits
            bootstrap = nxt[(t + 1).clamp(max=batch.num_steps - 1), b].float().max(-1).values
            bootstrap = torch.where(last, torch.zeros_like(bootstrap), bootstrap)
            y = batch.rewards[t, b] + float(cfg.gamma) * bootstrap
        loss = ((q - y) ** 2).mean()
        return run.update(loss, out, batch, {"q/mean": float(q.detach().mean()), "q/target": float(y.mean())})


def factory(cfg: Any, **_: Any) -> DQNTrainer:
    return DQNTrainer(cfg)
