"""Imitation and DAgger: the loss learns, β follows p^i, a killed run resumes to the same result."""

from __future__ import annotations

import math

import pytest
import torch
from agents_tiny import ListLogger, TinyNav, build_policy, make_ctx, one_thread
from omegaconf import OmegaConf
from torch import nn

from vln.errors import UserError
from vln.evaluation import evaluate
from vln.plugins.trainers import DaggerConfig, ImitationConfig
from vln.plugins.trainers.dagger import DaggerTrainer, beta_schedule
from vln.plugins.trainers.imitation import (
    DATA_DIR,
    Critic,
    ImitationTrainer,
    imitation_loss,
    inflection_weights,
    load_round,
    policy_gradient_loss,
    stop_weights,
)

single_thread = pytest.fixture(autouse=True)(one_thread)


class NoisyAux(nn.Module):
    """An aux task drawing from the global torch RNG (as the real ones subsample), so resuming
    must restore that RNG; optionally NaN from its ``nan_after``-th call."""

    loss_factor, num_steps, subsample_rate = 0.1, 1, 0.5

    def __init__(self, belief_size: int, nan_after: int = 0) -> None:
        super().__init__()
        self.head = nn.Linear(belief_size, 1)
        self.calls, self.nan_after = 0, nan_after

    def loss(self, beliefs, visual, actions, not_done, valid, extras):
        self.calls += 1
        keep = valid & (torch.rand(valid.shape) < self.subsample_rate)
        value = self.head(beliefs[keep]).pow(2).mean() if bool(keep.any()) else beliefs.sum() * 0.0
        if self.nan_after and self.calls >= self.nan_after:
            value = value * float("nan")
        return value, {"kept": float(keep.sum())}


def _dagger(**kw):
    return DaggerTrainer(OmegaConf.structured(DaggerConfig(**{"iterations": 2, "update_size": 8, "epochs": 2,
                                                              "batch_size": 4, "p": 0.5, **kw})))


def test_inflection_weights_and_the_per_episode_loss():
    expert = torch.tensor([[1, 3], [1, 3], [2, 3], [2, -1], [0, 0]])
    valid = torch.tensor([[True, True]] * 4 + [[True, False]])
    w = inflection_weights(expert, valid, 3.2)
    assert torch.allclose(w[:, 0], torch.tensor([3.2, 1.0, 3.2, 1.0, 3.2]))
    assert torch.allclose(w[:, 1], torch.tensor([3.2, 1.0, 1.0, 0.0, 0.0]))  # missing label, padding
    assert torch.equal(inflection_weights(expert, valid, 1.0), valid.float() * (expert >= 0).float())
    uniform = torch.zeros(5, 2, 4)
    assert math.isclose(float(imitation_loss(uniform, expert, w)), math.log(4), rel_tol=1e-6)
    # each episode is normalised by its own weight, then episodes are averaged
    logits = torch.zeros(5, 2, 4)
    logits[:, 0, :] = torch.tensor([0.0, 10.0, 10.0, 0.0])  # column 0: right at t0..3 only up to a tie
    ce0 = torch.nn.functional.cross_entropy(logits[:, 0], expert[:, 0], reduction="none")
    expected = ((w[:, 0] * ce0).sum() / w[:, 0].sum() + math.log(4)) / 2
    assert math.isclose(float(imitation_loss(logits, expert, w)), float(expected), rel_tol=1e-6)


def test_the_stop_weight_scales_the_expert_s_stop_labels_in_the_loss(tmp_path):
    expert = torch.tensor([[1, 2], [0, 1], [-1, 0]])
    assert torch.equal(stop_weights(expert, 0, 3.0), torch.tensor([[1.0, 1.0], [3.0, 1.0], [1.0, 3.0]]))
    first = {}
    for weight in (1.0, 3.0):
        logger = ListLogger()
        _dagger(iterations=1, epochs=1, stop_weight=weight, detour=0.0).fit(
            make_ctx(tmp_path / str(weight), build_policy("seq2seq"), TinyNav(train=8), logger=logger))
        first[weight] = logger.series("loss/task")[0]
    # the same seed, episodes and initial weights: only the STOP steps' share of the loss differs
    assert math.isfinite(first[3.0]) and first[3.0] != pytest.approx(first[1.0])
    with pytest.raises(UserError, match="trainer.stop_weight must be a finite number > 0, got 0.0"):
        _dagger(stop_weight=0.0)


def test_beta_is_p_to_the_iteration():
    assert [beta_schedule(0.75, i) for i in range(3)] == [1.0, 0.75, 0.5625]
    assert [beta_schedule(0.0, i) for i in range(3)] == [0.0, 0.0, 0.0]
    assert [beta_schedule(1.0, i) for i in range(3)] == [1.0, 1.0, 1.0]
    with pytest.raises(UserError, match=r"\[0, 1\]"):
        _dagger(p=1.5)
    with pytest.raises(UserError, match=r"trainer.detour must be in \[0, 1\]"):
        _dagger(detour=1.5)
    with pytest.raises(UserError, match=r"detour_steps >= 1"):
        _dagger(detour_steps=0)


def test_imitation_loss_decreases_and_checkpoints_every_epoch(tmp_path):
    benchmark = TinyNav(train=32, val=8)
    policy = build_policy("cma")
    logger = ListLogger()
    trainer = ImitationTrainer(OmegaConf.structured(ImitationConfig(epochs=6, batch_size=4, lr=3e-3)))
    trainer.fit(make_ctx(tmp_path, policy, benchmark, logger=logger))
    losses = logger.series("loss/task")
    assert len(losses) == 6 * 8
    assert sum(losses[-8:]) / 8 < 0.75 * sum(losses[:8]) / 8
    # no aux task: the total is the task loss and the progress monitor's (CMA's default, weight 1)
    monitor = logger.series("loss/progress_monitor")
    assert logger.series("loss/total") == pytest.approx([t + m for t, m in zip(losses, monitor, strict=True)])
    assert logger.records[0][1]["collect/sr"] == 1.0  # the expert's episodes
    assert not (tmp_path / DATA_DIR).exists()  # the episodes go once training is over
    ckpt = make_ctx(tmp_path, policy, benchmark).checkpoints
    assert ckpt.latest() is not None and ckpt.load()["trainer"] == {"name": "imitation", "step": 48,
                                                                     "iteration": 0, "epoch": 6, "batch": 0}


def test_a_cosine_schedule_takes_the_rate_from_lr_to_zero_over_the_run(tmp_path):
    logger = ListLogger()
    _dagger(lr=1e-3, lr_schedule="cosine", detour=0.0).fit(
        make_ctx(tmp_path, build_policy("seq2seq"), TinyNav(train=16), logger=logger))
    rates = logger.series("lr")
    assert len(rates) == 2 * 2 + 2 * 4  # round 0: 2 epochs of 8 episodes, round 1 of 16, batches of 4
    assert rates == pytest.approx([1e-3 * 0.5 * (1 + math.cos(math.pi * k / 12)) for k in range(12)])
    constant = ListLogger()
    _dagger(lr=1e-3, detour=0.0).fit(make_ctx(tmp_path / "c", build_policy("seq2seq"), TinyNav(train=16),
                                              logger=constant))
    assert constant.series("lr") == [1e-3] * 12
    with pytest.raises(UserError, match="trainer.lr_schedule must be constant or cosine, got 'step'"):
        _dagger(lr_schedule="step").fit(make_ctx(tmp_path / "s", build_policy("seq2seq"), TinyNav(train=16)))


def test_dagger_aggregates_rounds_with_decaying_beta(tmp_path):
    benchmark = TinyNav(train=32)
    logger = ListLogger()
    _dagger(iterations=3, keep_data=True, detour=0.0).fit(make_ctx(tmp_path, build_policy("seq2seq"),
                                                                    benchmark, logger=logger))
    assert logger.series("dagger/beta") == [1.0, 0.5, 0.25]
    assert logger.series("dagger/episodes") == [8.0, 16.0, 24.0]
    rounds = [load_round(tmp_path, i) for i in range(3)]
    assert [len(r) for r in rounds] == [8, 8, 8]
    # round 0 is pure teacher forcing; later rounds contain the policy's own (non-expert) actions
    assert all(torch.equal(e.actions, e.expert_actions) for e in rounds[0])
    assert any(not torch.equal(e.actions, e.expert_actions) for e in rounds[2])
    assert len(logger.series("loss/task")) == 2 * (2 + 4 + 6)


def test_the_policy_gradient_term_favours_the_own_actions_with_an_advantage():
    """Two actions taken equally often, one above its state's value and one below: a step on the
    term raises the first's probability and lowers the second's. Steps the policy did not choose
    (``own`` False) carry no gradient, nor does the advantage (the critic's value)."""
    logits = torch.zeros(3, 4, 4, requires_grad=True)
    actions = torch.tensor([[0, 1, 0, 1]] * 3)
    value = torch.zeros(3, 4, requires_grad=True)
    advantages = torch.tensor([[1.0, -1.0, 1.0, -1.0]] * 3) - value
    sampled = torch.full((3, 4), math.log(0.25))  # what the acting policy (these logits) gave them
    own = torch.tensor([[True] * 4, [True] * 4, [False] * 4])
    policy_gradient_loss(logits, actions, advantages, sampled, own).backward()
    grad = logits.grad
    assert (grad[:2, [0, 2], 0] < 0).all() and (grad[:2, [1, 3], 1] > 0).all()  # descent: up and down
    assert not grad[2].any() and value.grad is None
    none = policy_gradient_loss(logits, actions, advantages, sampled, own & False)
    assert float(none.detach()) == 0.0 and none.requires_grad


def test_the_policy_gradient_term_stops_pushing_once_the_policy_moved_past_the_clip():
    """PPO's clip: an action with a negative advantage whose probability has already fallen below
    (1 - ε) of what it was sampled with gets no more gradient, nor one with a positive advantage
    risen above (1 + ε); within the clip both still move."""
    actions = torch.tensor([[0, 1]])
    advantages = torch.tensor([[1.0, -1.0]])
    own = torch.ones(1, 2, dtype=torch.bool)
    for shift, moved in ((0.0, True), (0.5, False)):  # logit 0 ± 0.5 over 3 others: past the clip
        logits = torch.zeros(1, 2, 4)
        logits[0, 0, 0], logits[0, 1, 1] = shift, -shift
        logits.requires_grad_(True)
        policy_gradient_loss(logits, actions, advantages, torch.full((1, 2), math.log(0.25)), own).backward()
        assert bool(logits.grad.abs().sum() > 0) == moved


def test_the_critic_learns_each_state_s_return_so_a_stop_is_not_judged_by_the_batch_mean():
    """Beliefs of two kinds of state, one whose return is 1 (walking on pays) and one whose return
    is 0 (a STOP, after which nothing pays): fitted, the critic values each at its own return, so
    the STOP's advantage is ~0, where the batch mean (0.5) would have made it -0.5."""
    torch.manual_seed(0)
    critic = Critic(8)
    beliefs = torch.cat([torch.randn(32, 8) + 2.0, torch.randn(32, 8) - 2.0])
    returns = torch.cat([torch.ones(32), torch.zeros(32)])
    optimizer = torch.optim.Adam(critic.parameters(), lr=1e-2)
    for _ in range(300):
        optimizer.zero_grad()
        torch.nn.functional.mse_loss(critic(beliefs), returns).backward()
        optimizer.step()
    stop_advantage = (returns - critic(beliefs))[32:]
    assert stop_advantage.abs().max() < 0.1
    belief = torch.randn(4, 8, requires_grad=True)
    critic(belief).sum().backward()
    assert belief.grad is None  # the policy's features are left to the imitation loss


def test_dagger_adds_the_policy_gradient_on_its_own_rounds_only(tmp_path):
    """``trainer.rl_weight``: the critic fits from round 0 on; round 0 (the expert's) has no own
    steps, so no term; round 1's updates carry it where their batch holds some of its episodes,
    and train other weights than imitation alone."""
    weights = {}
    for rl in (0.0, 1.0):
        logger = ListLogger()
        policy = build_policy("seq2seq")
        _dagger(rl_weight=rl).fit(make_ctx(tmp_path / str(rl), policy, TinyNav(train=32), logger=logger))
        updates = [m for _, m in logger.records if "loss/task" in m]
        pg = [m.get("loss/policy_gradient") for m in updates]
        assert len(pg) == 2 * (2 + 4)
        if rl:
            assert pg[:4] == [None] * 4 and any(v is not None and v != 0 for v in pg[4:])
            assert all(math.isfinite(m["loss/critic"]) for m in updates)
        else:
            assert pg == [None] * len(pg) and not any("loss/critic" in m for m in updates)
        weights[rl] = torch.cat([p.detach().flatten() for p in policy.parameters()])
    assert not torch.equal(weights[0.0], weights[1.0])


class Killed(Exception):
    pass


class KillAt(ListLogger):
    def __init__(self, step: int) -> None:
        super().__init__()
        self.kill_step = step

    def log_metrics(self, step, metrics):
        if step == self.kill_step:
            raise Killed(step)
        super().log_metrics(step, metrics)


# iteration 1, epoch 1: resumes after a round and an epoch; with rl_weight the critic (in the
# checkpoint) sets the policy gradient of the resumed updates; with the cosine schedule the
# checkpoint says where the rate stood
@pytest.mark.parametrize("rl_weight, lr_schedule", [(0.0, "constant"), (1.0, "constant"), (0.0, "cosine")])
@pytest.mark.parametrize("kill_step", [10])
def test_a_killed_run_resumes_to_the_uninterrupted_result(tmp_path, kill_step, rl_weight, lr_schedule):
    benchmark = TinyNav(train=24, val=8)

    def run(run_dir, logger, resume, seed=0):
        policy = build_policy("cma", seed=seed, visual_dropout=0.3)  # its masks come from the RNG too
        aux = {"noisy": NoisyAux(policy.belief_size)}
        torch.manual_seed(123)  # what seed_everything does before fit in vln.experiment
        ctx = make_ctx(run_dir, policy, benchmark, resume=resume, aux_tasks=aux, logger=logger)
        _dagger(rl_weight=rl_weight, lr_schedule=lr_schedule).fit(ctx)
        return policy, aux["noisy"]

    whole, whole_aux = run(tmp_path / "a", ListLogger(), resume=False)
    with pytest.raises(Killed):
        run(tmp_path / "b", KillAt(kill_step), resume=False)
    resumed, resumed_aux = run(tmp_path / "b", ListLogger(), resume=True, seed=1)  # other init: loaded
    a, b = whole.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert torch.equal(whole_aux.head.weight, resumed_aux.head.weight)
    assert evaluate(whole, benchmark, "val") == evaluate(resumed, benchmark, "val")


# The stop is checked after every collected episode and every update. Round 0 collects 8
# episodes (checks 1-8) and trains 2 epochs of 2 batches (9-12); round 1 collects 8 (13-20), then
# trains 2 epochs of 4 batches over the 16 (21-28).
@pytest.mark.parametrize("stop_at, position", [
    (3, {"step": 0, "iteration": 0, "epoch": 0, "batch": 0}),  # round 0, its 3rd episode
    (15, {"step": 4, "iteration": 0, "epoch": 2, "batch": 0}),  # round 1, its 3rd episode
    (22, {"step": 6, "iteration": 1, "epoch": 0, "batch": 2}),  # round 1, epoch 0, its 2nd batch
])
def test_a_preempted_run_checkpoints_where_it_was_asked_and_resumes_exactly(tmp_path, monkeypatch,
                                                                              stop_at, position):
    from vln import preemption

    benchmark = TinyNav(train=24, val=8)

    def run(run_dir, resume, stop_at=0, seed=0):
        checks = []
        monkeypatch.setattr(preemption, "requested", lambda: (checks.append(1), len(checks) == stop_at)[1])
        policy = build_policy("seq2seq", seed=seed, visual_dropout=0.3)
        aux = {"noisy": NoisyAux(policy.belief_size)}
        torch.manual_seed(123)
        _dagger().fit(make_ctx(run_dir, policy, benchmark, resume=resume, aux_tasks=aux))
        return policy

    whole = run(tmp_path / "a", False)
    with pytest.raises(preemption.Preempted):
        run(tmp_path / "b", False, stop_at=stop_at)
    state = make_ctx(tmp_path / "b", whole, benchmark).checkpoints.load()
    assert state["trainer"] == {"name": "dagger", **position}
    resumed = run(tmp_path / "b", True, seed=1)
    a, b = whole.state_dict(), resumed.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_a_nan_loss_names_the_update_and_keeps_the_last_checkpoint(tmp_path):
    benchmark = TinyNav(train=16)
    policy = build_policy("cma")
    noisy = NoisyAux(policy.belief_size, nan_after=6)
    ctx = make_ctx(tmp_path, policy, benchmark, aux_tasks={"noisy": noisy})
    trainer = ImitationTrainer(OmegaConf.structured(ImitationConfig(epochs=3, batch_size=4)))
    with pytest.raises(UserError, match=r"non-finite loss .* at update 6 .*step_000000004"):
        trainer.fit(ctx)
    assert ctx.checkpoints.latest().name == "step_000000004"


@pytest.mark.parametrize("frozen", ["all", "backbone"])
def test_frozen_visual_features_are_stored_instead_of_images(tmp_path, frozen):
    benchmark = TinyNav(train=8)
    policy = build_policy("cma", vision=frozen)
    assert policy.visual_frozen
    before = {k: v.clone() for k, v in policy.visual_encoder.state_dict().items()}
    cfg = ImitationConfig(epochs=1, batch_size=4, lr=1e-2, keep_data=True)
    ImitationTrainer(OmegaConf.structured(cfg)).fit(make_ctx(tmp_path, policy, benchmark))
    stored = load_round(tmp_path, 0)[0].obs
    assert "rgb" not in stored and "depth" not in stored
    assert all(k.startswith("visual_feats/") for k in stored if k != "blocked")
    after = policy.visual_encoder.state_dict()
    assert torch.equal(before["rgb.weight"], after["rgb.weight"])  # frozen backbone untouched
    assert torch.equal(before["head.weight"], after["head.weight"]) == (frozen == "all")
    assert not build_policy("cma").visual_frozen


@pytest.mark.parametrize("async_envs", [True, False])
def test_an_acting_round_runs_the_frozen_backbone_once_per_frame(tmp_path, async_envs):
    """A DAgger round stores the features the policy acted on instead of encoding its frames again."""
    from vln.plugins.trainers.imitation import collect_dataset, detours
    from vln.rollout import make_vector_env, run_episodes

    benchmark = TinyNav(train=8)
    policy = build_policy("cma", vision="backbone")
    rows: list[int] = []
    policy.visual_encoder.rgb.register_forward_hook(lambda module, args, out: rows.append(args[0].shape[0]))
    cfg = OmegaConf.structured(DaggerConfig(num_envs=2, async_envs=async_envs))
    episodes = collect_dataset(make_ctx(tmp_path, policy, benchmark), cfg, iteration=1, beta=0.5,
                               num_episodes=6, description="collect", save=lambda: None)
    assert set(rows) == {2}  # the two environments' frames of a step, never an episode's again
    stored = [episodes[i].obs for i in range(len(episodes))]
    assert all(set(obs) == {"visual_feats/rgb", "visual_feats/depth", "blocked"} for obs in stored)
    assert policy.cache_visual(stored[0]) is stored[0]  # encoded once, never again

    # The same round played on raw frames and encoded afterwards: the same episodes and features.
    seed = 1  # collect_dataset's: the run's seed (0) * 1000 + the round
    envs = make_vector_env(benchmark, benchmark.train_split, 2, seed=seed, shuffle=True, asynchronous=False)
    generator = torch.Generator().manual_seed(seed)
    raw = list(run_episodes(policy.eval(), envs, [3, 3], beta=0.5, generator=generator, seed=seed,
                            detour=cfg.detour, detours=detours(cfg.detour_steps)))  # the default's
    envs.close()
    by_order = sorted(zip(stored, episodes.infos, strict=True), key=lambda e: str(e[1]["episode_id"]))
    replayed = sorted(((policy.cache_visual(ep.obs), ep.infos[0]) for _, _, ep in raw),
                      key=lambda e: str(e[1]["episode_id"]))
    assert len(by_order) == len(replayed) == 6
    for (features, _), (expected, _) in zip(by_order, replayed, strict=True):
        for key, value in expected.items():
            assert torch.allclose(features[key], value, atol=1e-6), key


def test_progress_monitor_and_aux_tasks_add_to_the_loss(tmp_path):
    from vln.plugins.auxtasks.progress import factory as progress_factory

    benchmark = TinyNav(train=8)
    policy = build_policy("cma", progress_monitor=True, aux={"progress": {}})
    task = progress_factory(OmegaConf.create({"name": "progress", "loss_factor": 0.2, "subsample_rate": 1.0,
                                              "hidden_size": 8}),
                            belief_size=policy.belief_size, visual_size=policy.visual_size, num_actions=4)
    logger = ListLogger()
    ImitationTrainer(OmegaConf.structured(ImitationConfig(epochs=1, batch_size=4))).fit(
        make_ctx(tmp_path, policy, benchmark, aux_tasks={"progress": task}, logger=logger))
    step, metrics = logger.records[0]
    expected = {"loss/task", "loss/total", "loss/progress_monitor", "aux/progress", "fusion/entropy"}
    assert expected <= set(metrics)
    assert metrics["loss/total"] != metrics["loss/task"]


def test_batches_group_similar_lengths_and_cover_the_epoch_once():
    import numpy as np

    from vln.plugins.trainers.imitation import length_buckets, num_batches

    class Lengths(list):
        @property
        def lengths(self):
            return list(self)

    episodes = Lengths(np.random.default_rng(0).integers(5, 100, size=203).tolist())
    batches = length_buckets(np.random.default_rng(1), episodes, 4)
    flat = np.concatenate(batches)
    assert sorted(flat.tolist()) == list(range(203))
    spread = np.mean([np.ptp([episodes[i] for i in b]) for b in batches])
    shuffled = np.random.default_rng(2).permutation(203)
    random_spread = np.mean([np.ptp([episodes[i] for i in shuffled[s:s + 4]]) for s in range(0, 203, 4)])
    assert spread < 0.5 * random_spread
    again = length_buckets(np.random.default_rng(1), episodes, 4)
    assert all(np.array_equal(a, b) for a, b in zip(batches, again, strict=True))
    for size in (1, 4, 63, 64, 65, 203, 800):  # what a cosine schedule's length is counted by
        assert num_batches(size, 4) == len(length_buckets(np.random.default_rng(0), Lengths([1] * size), 4))


@pytest.mark.parametrize("ablate", [False, True])
def test_the_language_probe_sees_when_the_policy_starts_to_read(tmp_path, ablate):
    """TinyNav's goal is named only by the instruction. A policy first imitates what vision alone
    predicts (gain ~0), then reads (the loss with swapped instructions rises above its own); a
    policy whose instruction is blanked loses exactly the same with any instruction."""
    epochs = 3 if ablate else 30
    benchmark = TinyNav(train=64, val=8)
    # VLN-CE's CMA, whose reading README's figures of the probe describe: the progress monitor
    # (the default) also learns TinyNav, and its run reads later (gain 0.04 at epoch 30)
    policy = build_policy("cma", ablate_instruction=ablate, progress_monitor=False)
    logger = ListLogger()
    trainer = ImitationTrainer(OmegaConf.structured(ImitationConfig(epochs=epochs, batch_size=4, lr=3e-3)))
    trainer.fit(make_ctx(tmp_path, policy, benchmark, logger=logger))
    gains = logger.series("language/gain")
    assert len(gains) == epochs and all(math.isfinite(g) for g in gains)
    own, swapped = logger.series("language/loss_own")[-1], logger.series("language/loss_swapped")[-1]
    assert gains[-1] == pytest.approx(swapped - own)
    if ablate:
        assert gains == [0.0] * epochs
    else:
        assert abs(gains[0]) < 0.02 and gains[-1] > 0.1
