"""The RL-section trainers (supervised, bandit, reinforce, dqn, oracle_planner): they learn, their
losses stay finite, they resume exactly, select on dev, and run on a VLN-style env too."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from agents_tiny import ListLogger, TinyNav, build_policy, make_ctx, one_thread
from blocks_helpers import hand_benchmark, hand_episodes
from omegaconf import OmegaConf
from torch import nn

from vln.errors import UserError
from vln.plugins.policies import MisraConfig, OraclePlannerConfig
from vln.plugins.policies.misra import factory as misra_factory
from vln.plugins.policies.misra import oracle_planner_factory
from vln.plugins.trainers import (
    BanditConfig,
    DQNConfig,
    OraclePlannerTrainerConfig,
    ReinforceConfig,
    SupervisedConfig,
)
from vln.plugins.trainers.bandit import BanditTrainer, immediate_reward
from vln.plugins.trainers.dqn import DQNTrainer, EpsilonGreedy, Replay, epsilon_at
from vln.plugins.trainers.oracle_planner import OraclePlannerTrainer
from vln.plugins.trainers.reinforce import ReinforceTrainer
from vln.plugins.trainers.supervised import (
    BEST,
    StepBatch,
    SupervisedTrainer,
    grouped,
    imitation_loss,
    step_minibatches,
)
from vln.rollout import Rollout, returns_to_go

single_thread = pytest.fixture(autouse=True)(one_thread)
SMALL = {"episodes_per_epoch": 6, "select_episodes": 2, "batch_size": 8}


class ProbeAux(nn.Module):
    """An aux loss on the belief: the trainers must add loss_factor times it."""

    loss_factor, num_steps, subsample_rate = 0.5, 1, 1.0

    def __init__(self, size: int) -> None:
        super().__init__()
        self.head = nn.Linear(size, 1)

    def loss(self, beliefs, visual, actions, not_done, valid, extras):
        return self.head(beliefs[valid]).pow(2).mean(), {"n": float(valid.sum())}


def _blocks(head: str = "factored", horizon: int = 40):
    torch.manual_seed(0)
    bench = hand_benchmark(hand_episodes(), image_size=64, horizon=horizon)
    return misra_factory(OmegaConf.structured(MisraConfig(head=head)), benchmark=bench), bench


def _fit(trainer, policy, bench, tmp_path, **kw):
    logger = ListLogger()
    ctx = make_ctx(tmp_path, policy, bench, logger=logger, **kw)
    trainer.fit(ctx)
    return logger, ctx


def _finite_losses(logger) -> list[float]:
    losses = logger.series("loss/total")
    assert losses and all(np.isfinite(losses))
    return losses


def test_supervised_learns_the_demonstrations_and_keeps_the_best(tmp_path):
    policy, bench = _blocks()
    trainer = SupervisedTrainer(OmegaConf.structured(SupervisedConfig(epochs=6, **SMALL)))
    logger, ctx = _fit(trainer, policy, bench, tmp_path)
    epoch_losses = logger.series("train/loss")
    assert epoch_losses[-1] < 0.7 * epoch_losses[0]
    _finite_losses(logger)
    best = ctx.checkpoints.load(ctx.checkpoints.dir / BEST)
    for k, v in policy.state_dict().items():
        if isinstance(v, torch.Tensor):
            torch.testing.assert_close(v, best["policy"][k])  # the selected weights are left in place
    scores = logger.series("select/dev/distance_error")
    assert logger.series("select/best")[-1] == pytest.approx(min(scores))


def test_supervised_resumes_to_the_same_weights(tmp_path):
    cfg = dict(SMALL, epochs=2)
    straight, bench = _blocks()
    _fit(SupervisedTrainer(OmegaConf.structured(SupervisedConfig(**cfg))), straight, bench, tmp_path / "a")
    resumed, bench = _blocks()
    _fit(
        SupervisedTrainer(OmegaConf.structured(SupervisedConfig(**dict(cfg, epochs=1)))),
        resumed,
        bench,
        tmp_path / "b",
    )
    again, bench = _blocks()
    logger, _ = _fit(
        SupervisedTrainer(OmegaConf.structured(SupervisedConfig(**cfg))),
        again,
        bench,
        tmp_path / "b",
        resume=True,
    )
    assert len(logger.series("train/loss")) == 1  # only the second epoch ran
    assert set(logger.series("train/epoch")) == {1.0}
    for (k, v), w in zip(straight.state_dict().items(), again.state_dict().values(), strict=True):
        if isinstance(v, torch.Tensor):
            torch.testing.assert_close(v, w, msg=k)


def test_a_stop_during_model_selection_resumes_with_that_selection(tmp_path, monkeypatch):
    """A signal is heeded within a selection episode; the resumed run selects again, then goes on."""
    import vln.plugins.trainers.supervised as supervised
    from vln import preemption

    real_evaluate, passes, stop_in = supervised.evaluate, [], {"pass": 0}

    def counted(*args, **kwargs):
        passes.append(len(passes) + 1)
        try:
            return real_evaluate(*args, **kwargs)
        finally:
            passes[-1] = 0  # the pass is over: no stop outside it
    monkeypatch.setattr(supervised, "evaluate", counted)
    monkeypatch.setattr(preemption, "requested",
                        lambda: bool(stop_in["pass"] and passes and passes[-1] == stop_in["pass"]))

    def fit(run_dir, resume=False):
        passes.clear()
        policy, bench = _blocks()
        trainer = SupervisedTrainer(OmegaConf.structured(SupervisedConfig(**dict(SMALL, epochs=3))))
        logger, ctx = _fit(trainer, policy, bench, run_dir, resume=resume)
        return policy, logger, ctx

    whole, whole_log, _ = fit(tmp_path / "a")
    stop_in["pass"] = 2  # the selection after the second epoch
    with pytest.raises(preemption.Preempted):
        fit(tmp_path / "b")
    stopped = make_ctx(tmp_path / "b", whole, _blocks()[1]).checkpoints.load()
    assert stopped["trainer"]["position"] == {"epoch": 2, "selecting": True}
    stop_in["pass"] = 0
    resumed, resumed_log, ctx = fit(tmp_path / "b", resume=True)
    # the selection again, then only the third epoch
    assert len(resumed_log.series("train/loss")) == 1 and set(resumed_log.series("train/epoch")) == {2.0}
    assert len(resumed_log.series("select/best")) == 2
    assert resumed_log.series("select/best")[-1] == whole_log.series("select/best")[-1]
    for (k, v), w in zip(whole.state_dict().items(), resumed.state_dict().values(), strict=True):
        if isinstance(v, torch.Tensor):
            torch.testing.assert_close(v, w, msg=k)


@pytest.mark.parametrize(
    "trainer_cls, config", [(BanditTrainer, BanditConfig), (ReinforceTrainer, ReinforceConfig)]
)
def test_policy_gradient_trainers_start_supervised_then_act(tmp_path, trainer_cls, config):
    policy, bench = _blocks()
    cfg = OmegaConf.structured(config(epochs=1, init_epochs=1, init_episodes=4, collect_episodes=3, **SMALL))
    direction = []
    original = policy.reset_direction_head
    policy.reset_direction_head = lambda: (direction.append(policy.direction_head.weight.clone()), original())
    logger, _ = _fit(trainer_cls(cfg), policy, bench, tmp_path, aux_tasks={"probe": ProbeAux(120)})
    _finite_losses(logger)
    assert direction, "the direction head is re-drawn after the supervised start"
    assert logger.series("init/train/loss") and logger.series("loss/pg") and logger.series("entropy")
    assert logger.series("aux/probe"), "aux losses are added"


def test_bandit_uses_the_immediate_reward_and_reinforce_the_return():
    rewards = torch.tensor([[1.0, -1.0], [2.0, 0.5], [3.0, 0.0]])
    valid = torch.tensor([[True, True], [True, True], [True, False]])
    batch = Rollout(
        obs={},
        instructions=["a", "b"],
        actions=torch.zeros(3, 2, dtype=torch.long),
        expert_actions=torch.zeros(3, 2, dtype=torch.long),
        rewards=rewards,
        not_done=torch.tensor([[False, False], [True, True], [True, True]]),
        valid=valid,
        infos=[{}, {}],
    )
    torch.testing.assert_close(immediate_reward(batch), torch.tensor([[1.0, -1.0], [2.0, 0.5], [3.0, 0.0]]))
    torch.testing.assert_close(returns_to_go(batch.rewards, batch.valid),
                               torch.tensor([[6.0, -0.5], [5.0, 0.5], [3.0, 0.0]]))
    # discounted (trainer.rl_gamma): each later reward counts γ per step less; padding still 0
    torch.testing.assert_close(returns_to_go(batch.rewards, batch.valid, 0.5),
                               torch.tensor([[1 + 1 + 0.75, -1 + 0.25], [2 + 1.5, 0.5], [3.0, 0.0]]))


def test_step_minibatches_mix_episodes_and_use_every_step_once():
    """Misra-style minibatches: every valid step of the rollout lands in exactly one minibatch of
    at most ``steps``, padding never does, and a minibatch mixes episodes."""
    lengths = [5, 2, 7, 4]
    valid = torch.zeros(7, 4, dtype=torch.bool)
    for b, n in enumerate(lengths):
        valid[:n, b] = True
    batches = step_minibatches(_rollout_of(valid), 5, np.random.default_rng(0))
    counts = torch.zeros(valid.numel(), dtype=torch.long)
    for index in batches:
        counts.index_add_(0, index, torch.ones_like(index))
    assert torch.equal(counts.view_as(valid), valid.long()), "each valid step once, padding never"
    assert [len(index) for index in batches] == [5, 5, 5, 3]
    assert all(len(set((index % 4).tolist())) > 1 for index in batches[:3]), "several episodes per minibatch"


def _rollout_of(valid: torch.Tensor) -> Rollout:
    steps, episodes = valid.shape
    zeros = torch.zeros(steps, episodes, dtype=torch.long)
    return Rollout(
        obs={"x": torch.arange(steps * episodes).view(steps, episodes)},
        instructions=[f"i{b}" for b in range(episodes)],
        actions=zeros,
        expert_actions=zeros,
        rewards=torch.zeros(steps, episodes),
        not_done=torch.ones(steps, episodes, dtype=torch.bool),
        valid=valid,
        infos=[{}] * episodes,
    )


def test_step_batch_gathers_each_step_with_its_own_episode():
    """A gathered step keeps its observation, previous action, not_done, expert label and its own
    episode's instruction (each distinct instruction listed once)."""
    valid = torch.ones(3, 4, dtype=torch.bool)
    rollout = _rollout_of(valid)
    rollout.actions = torch.arange(12).view(3, 4) + 100
    rollout.expert_actions = torch.arange(12).view(3, 4) + 200
    rollout.not_done[0] = False
    index = torch.tensor([9, 1, 5, 10])  # (t, b) = (2, 1), (0, 1), (1, 1), (2, 2)
    batch = StepBatch.gather(rollout, index, rollout.prev_actions())
    assert batch.obs["x"].tolist() == [9, 1, 5, 10]
    assert [batch.texts[i] for i in batch.text_index.tolist()] == ["i1", "i1", "i1", "i2"]
    assert sorted(batch.texts) == ["i1", "i2"]
    assert batch.prev_actions.tolist() == [105, 0, 101, 106]
    assert batch.not_done.tolist() == [True, False, True, True]
    assert batch.expert_actions.tolist() == [209, 201, 205, 210]


def test_mixed_step_update_equals_the_sequence_pass_over_the_same_steps():
    """The fast path (``StepBatch``: one encoding per instruction, gathered images, ``policy.step``)
    must give the loss and gradients of ``policy.sequence`` over the whole rollout with ``valid``
    narrowed to the same steps, which encodes every episode's instruction."""
    from vln.plugins.policies.baselines import OraclePolicy
    from vln.rollout import collect, make_vector_env

    policy, bench = _blocks()
    stop = len(bench.action_names) - 1
    envs = make_vector_env(bench, bench.train_split, 1, seed=3, shuffle=True)
    rollout = collect(OraclePolicy(len(bench.action_names), stop), envs, 5, deterministic=True)
    envs.close()
    index = step_minibatches(rollout, 7, np.random.default_rng(1))[0]
    mask = torch.zeros(rollout.valid.numel(), dtype=torch.bool)
    mask[index] = True
    narrowed = dataclasses.replace(rollout, valid=mask.view_as(rollout.valid))

    def loss_and_grads(fn):
        policy.zero_grad()
        loss = fn()
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in policy.parameters() if p.grad is not None]

    def slow():
        out = policy.sequence(
            narrowed.obs,
            policy.encode_instruction(narrowed.instructions),
            narrowed.prev_actions(),
            narrowed.not_done,
            valid=narrowed.valid,
        )
        return imitation_loss(out, narrowed, stop=stop, stop_weight=13.0)

    def fast():
        batch = StepBatch.gather(rollout, index, rollout.prev_actions())
        return imitation_loss(batch.forward(policy), batch, stop=stop, stop_weight=13.0)

    (slow_loss, slow_grads), (fast_loss, fast_grads) = loss_and_grads(slow), loss_and_grads(fast)
    torch.testing.assert_close(fast_loss, slow_loss)
    assert len(fast_grads) == len(slow_grads)
    for f, s in zip(fast_grads, slow_grads, strict=True):
        torch.testing.assert_close(f, s, rtol=1e-4, atol=1e-6)


def test_stop_weight_scales_only_the_stop_steps_of_the_imitation_loss():
    """stop_weight is what makes a short-trained policy stop (README): it must multiply the STOP
    steps' cross-entropy, leave move steps alone, keep the step-count normaliser and ignore padding."""
    stop = 3
    logits = torch.log_softmax(
        torch.tensor(
            [[[2.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]], [[0.0, 0.0, 3.0, 0.0], [1.0, 1.0, 1.0, 1.0]]]
        ),
        -1,
    )
    expert = torch.tensor([[0, stop], [stop, 1]])
    valid = torch.tensor([[True, True], [True, False]])
    batch = Rollout(
        obs={},
        instructions=["a", "b"],
        actions=expert,
        expert_actions=expert,
        rewards=torch.zeros(2, 2),
        not_done=torch.tensor([[False, False], [True, True]]),
        valid=valid,
        infos=[{}, {}],
    )
    out = type("Out", (), {"logits": logits})()
    ce = -logits.gather(-1, expert.unsqueeze(-1)).squeeze(-1)
    plain = (ce[0, 0] + ce[0, 1] + ce[1, 0]) / 3
    weighted = (ce[0, 0] + 4 * ce[0, 1] + 4 * ce[1, 0]) / 3
    torch.testing.assert_close(imitation_loss(out, batch), plain)
    torch.testing.assert_close(imitation_loss(out, batch, stop=stop, stop_weight=1.0), plain)
    torch.testing.assert_close(imitation_loss(out, batch, stop=stop, stop_weight=4.0), weighted)


def test_dqn_runs_on_q_values_and_refuses_probabilities(tmp_path):
    policy, bench = _blocks(head="q", horizon=8)  # epsilon-greedy episodes run to the horizon
    cfg = OmegaConf.structured(DQNConfig(epochs=2, replay_size=40, collect_episodes=3, **SMALL))
    logger, _ = _fit(DQNTrainer(cfg), policy, bench, tmp_path)
    _finite_losses(logger)
    assert logger.series("train/epsilon")[-1] < 1.0
    factored, bench = _blocks()
    with pytest.raises(UserError, match="policy.head=q"):
        _fit(DQNTrainer(cfg), factored, bench, tmp_path / "f")


def test_epsilon_greedy_replay_and_prioritised_sweeping():
    assert epsilon_at(0, 1.0, 0.1, 100) == 1.0 and epsilon_at(50, 1.0, 0.1, 100) == pytest.approx(0.55)
    assert epsilon_at(10**6, 1.0, 0.1, 100) == pytest.approx(0.1)

    class Constant(nn.Module):
        def step(self, obs, instruction, state, prev_action, not_done):
            from vln.interfaces import PolicyOutput

            return PolicyOutput(torch.tensor([[0.0, 3.0, 1.0, 2.0]]), state, None, None, {})

    out = EpsilonGreedy(Constant(), 0.2).step({}, None, None, None, None)
    torch.testing.assert_close(out.logits.exp(), torch.tensor([[0.05, 0.85, 0.05, 0.05]]))

    def ep(rewards):
        n = len(rewards)
        return Rollout(
            obs={},
            instructions=["x"],
            actions=torch.zeros(n, 1, dtype=torch.long),
            expert_actions=torch.zeros(n, 1, dtype=torch.long),
            rewards=torch.tensor(rewards, dtype=torch.float32)[:, None],
            not_done=torch.tensor([False] + [True] * (n - 1))[:, None],
            valid=torch.ones(n, 1, dtype=torch.bool),
            infos=[{}],
        )

    replay = Replay(12)
    for _ in range(4):
        replay.add(ep([-0.02, -0.02, -0.02, 1.0]))
    assert len(replay.episodes) == 3 and replay.size == 12  # the oldest whole episode dropped
    picks = replay.sample(np.random.default_rng(0), 8, rho=0.5, min_reward=0.0)
    positive = sum(float(replay.episodes[e].rewards[t, 0]) >= 0 for e, t in picks)
    assert len(picks) == 8 and positive >= 3  # all three rewarded transitions are in the batch


def test_oracle_planner_trainer_fits_both_heads(tmp_path):
    bench = hand_benchmark(hand_episodes(), image_size=64)
    torch.manual_seed(0)
    policy = oracle_planner_factory(OmegaConf.structured(OraclePlannerConfig()), benchmark=bench)
    cfg = OmegaConf.structured(
        OraclePlannerTrainerConfig(epochs=4, episodes_per_epoch=6, batch_size=6, select_episodes=2, lr=3e-3)
    )
    logger, _ = _fit(OraclePlannerTrainer(cfg), policy, bench, tmp_path)
    block, target = logger.series("loss/block"), logger.series("loss/target")
    assert block[-1] < block[0] and target[-1] < target[0]
    assert logger.series("select/dev/distance_error")


@pytest.mark.parametrize("trainer", ["supervised", "bandit", "dqn"])
def test_trainers_run_on_a_vln_env_with_a_recurrent_policy(tmp_path, trainer):
    bench = TinyNav(train=12, val=3, max_steps=8)
    policy = build_policy("seq2seq")
    common = {"epochs": 1, "episodes_per_epoch": 6, "select_episodes": 2, "batch_size": 8}
    cfg = {
        "supervised": lambda: SupervisedTrainer(OmegaConf.structured(SupervisedConfig(**common))),
        "bandit": lambda: BanditTrainer(
            OmegaConf.structured(BanditConfig(init_epochs=1, init_episodes=3, **common))
        ),
        "dqn": lambda: DQNTrainer(OmegaConf.structured(DQNConfig(replay_size=20, **common))),
    }[trainer]
    logger, _ = _fit(cfg(), policy, bench, tmp_path)
    _finite_losses(logger)
    assert logger.series("select/val/sr"), "selection on the VLN benchmark's first eval split by its metric"


def test_grouped_makes_minibatches_of_whole_episodes():
    def ep(n):
        return Rollout(
            obs={},
            instructions=["x"],
            actions=torch.zeros(n, 1, dtype=torch.long),
            expert_actions=torch.zeros(n, 1, dtype=torch.long),
            rewards=torch.zeros(n, 1),
            not_done=torch.tensor([False] + [True] * (n - 1))[:, None],
            valid=torch.ones(n, 1, dtype=torch.bool),
            infos=[{}],
        )

    batches = grouped([ep(5), ep(4), ep(9), ep(2)], 8)
    assert [b.num_episodes for b in batches] == [2, 1, 1]
    assert [int(b.valid.sum()) for b in batches] == [9, 9, 2]


@pytest.mark.slow
def test_supervised_beats_stop_on_hand_made_episodes(tmp_path):
    """Where the agent can be trained to convergence (six episodes whose instruction names the block
    and the direction), SUPERVISED's greedy policy beats STOP under dev selection."""
    bench = hand_benchmark(hand_episodes(), image_size=64, horizon=12)
    torch.manual_seed(0)
    policy = misra_factory(OmegaConf.structured(MisraConfig()), benchmark=bench)
    cfg = OmegaConf.structured(SupervisedConfig(epochs=20, episodes_per_epoch=24, select_episodes=6))
    logger, _ = _fit(SupervisedTrainer(cfg), policy, bench, tmp_path)
    stop = np.mean([np.linalg.norm(e.start - e.goal, axis=1).sum() / e.side_length for e in hand_episodes()])
    assert min(logger.series("select/dev/distance_error")) < 0.6 * stop
