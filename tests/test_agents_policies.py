"""Policies: step-by-step acting computes what sequence-mode training computes; baselines behave."""

from __future__ import annotations

import pytest
import torch
from agents_tiny import TinyNav, build_policy, one_thread
from omegaconf import OmegaConf

from vln.errors import UserError
from vln.evaluation import evaluate
from vln.plugins.policies.baselines import OraclePolicy, RandomPolicy, StopPolicy, stop_index
from vln.rollout import collect, make_vector_env

single_thread = pytest.fixture(autouse=True)(one_thread)


def _rollout(n: int = 5, beta: float = 0.6):
    """Episodes mixing the expert's actions with random moves (never a random STOP)."""
    benchmark = TinyNav()
    envs = make_vector_env(benchmark, "train", 1, seed=3)
    wanderer = RandomPolicy(4, 0, [0.0, 0.6, 0.2, 0.2], seed=2)
    try:
        return collect(wanderer, envs, n, beta=beta, generator=torch.Generator().manual_seed(1), seed=3)
    finally:
        envs.close()


def _stepwise(policy, rollout, instruction):
    state = policy.initial_state(rollout.num_episodes)
    prev = rollout.prev_actions()
    logits, beliefs = [], []
    for t in range(rollout.num_steps):
        obs = {k: v[t] for k, v in rollout.obs.items()}
        out = policy.step(obs, instruction, state, prev[t], rollout.not_done[t])
        state = out.state
        logits.append(out.logits)
        beliefs.append(out.belief)
    return torch.stack(logits), torch.stack(beliefs)


@pytest.mark.parametrize("kind,extra", [
    ("cma", {}),
    ("cma", {"progress_monitor": True}),
    ("seq2seq", {}),
    ("seq2seq", {"use_prev_action": True, "progress_monitor": True}),
])
def test_step_by_step_equals_sequence(kind, extra):
    rollout = _rollout()
    policy = build_policy(kind, **extra).eval()
    with torch.no_grad():
        instruction = policy.encode_instruction(rollout.instructions)
        seq = policy.sequence(rollout.obs, instruction, rollout.prev_actions(), rollout.not_done)
        step_logits, step_beliefs = _stepwise(policy, rollout, instruction)
    assert seq.logits.shape == (rollout.num_steps, rollout.num_episodes, 4)
    assert seq.belief.shape == (rollout.num_steps, rollout.num_episodes, policy.belief_size)
    assert seq.visual.shape == (rollout.num_steps, rollout.num_episodes, policy.visual_size)
    assert torch.allclose(seq.logits, step_logits, atol=1e-5)
    assert torch.allclose(seq.belief, step_beliefs, atol=1e-5)
    if extra.get("progress_monitor"):
        assert seq.extras["progress"].shape == (rollout.num_steps, rollout.num_episodes)


def test_state_resets_where_not_done_is_false():
    """Two episodes back to back in one column: the second does not depend on the first."""
    rollout = _rollout(2)
    policy = build_policy("cma").eval()
    a, b = rollout.split()
    obs = {k: torch.cat([a.obs[k], b.obs[k]]) for k in a.obs}
    not_done = torch.cat([a.not_done, b.not_done])
    prev = torch.cat([a.prev_actions(), b.prev_actions()])
    blanked = {k: v.clone() for k, v in obs.items()}
    blanked["rgb"][: a.num_steps] = 0
    with torch.no_grad():
        instruction = policy.encode_instruction(a.instructions)
        joint = policy.sequence(obs, instruction, prev, not_done)
        alone = policy.sequence(a.obs, instruction, a.prev_actions(), a.not_done)
        again = policy.sequence(blanked, instruction, prev, not_done)
    assert torch.allclose(joint.logits[: a.num_steps], alone.logits, atol=1e-6)
    assert torch.allclose(joint.logits[a.num_steps:], again.logits[a.num_steps:], atol=1e-6)
    assert not torch.allclose(joint.logits[: a.num_steps], again.logits[: a.num_steps])


@pytest.mark.parametrize("kind", ["cma", "seq2seq"])
def test_visual_dropout_drops_the_same_channels_at_every_step_of_an_episode_and_only_in_training(kind):
    rollout = _rollout(3)
    policy = build_policy(kind, visual_dropout=0.5)
    plain = build_policy(kind)  # the same weights (same seed), no dropout
    torch.manual_seed(0)
    policy.train()
    features = policy._encode_visual(rollout.obs)
    for m, (spatial, pooled) in features.items():
        reference = plain._encode_visual(rollout.obs)[m]
        live = reference[1].abs().sum(0) > 0  # (B, D): channels not zero anyway (ReLU)
        dropped = (pooled.abs().sum(0) == 0) & live  # zero at every step of the episode
        kept = live & ~dropped
        assert dropped.any() and kept.any()
        assert (dropped[0] != dropped[1]).any() or (dropped[1] != dropped[2]).any()  # a mask per episode
        assert torch.allclose(pooled[:, kept], 2.0 * reference[1][:, kept])  # the rest scaled by 1 / (1 - p)
        assert (spatial.abs().sum((0, 2)) == 0)[dropped].all()  # the cells lose the same channels
    policy.eval()
    with torch.no_grad():
        evaluated, reference = policy._encode_visual(rollout.obs), plain._encode_visual(rollout.obs)
        for m in evaluated:
            assert all(torch.equal(a, b) for a, b in zip(evaluated[m], reference[m], strict=True))


def test_visual_dropout_outside_its_range_is_a_one_line_error():
    with pytest.raises(UserError, match="visual_dropout must be in"):
        build_policy("cma", visual_dropout=1.0)


@pytest.mark.parametrize("kind", ["cma", "seq2seq"])
def test_fusion_step_equals_sequence_and_exposes_task_beliefs(kind):
    aux = {"cpca": {"loss_factor": 0.5}, "gid": {"loss_factor": 0.2}}
    rollout = _rollout(3)
    policy = build_policy(kind, aux=aux).eval()
    assert policy.fusion is not None
    with torch.no_grad():
        instruction = policy.encode_instruction(rollout.instructions)
        seq = policy.sequence(rollout.obs, instruction, rollout.prev_actions(), rollout.not_done)
        step_logits, _ = _stepwise(policy, rollout, instruction)
    assert torch.allclose(seq.logits, step_logits, atol=1e-5)
    assert sorted(seq.extras["aux_beliefs"]) == ["cpca", "gid"]
    assert seq.extras["aux_beliefs"]["gid"].shape == seq.belief.shape


@pytest.mark.parametrize("kind", ["cma", "seq2seq"])
def test_no_aux_means_no_fusion_and_the_same_model(kind):
    plain = build_policy(kind)
    empty = build_policy(kind, aux={})
    shared = build_policy(kind, aux={"cpca": {}}, fusion="shared")
    assert plain.fusion is None and empty.fusion is None and shared.fusion is None
    for other in (empty, shared):
        a, b = plain.state_dict(), other.state_dict()
        assert a.keys() == b.keys()
        assert all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("kind", ["cma", "seq2seq"])
def test_ablated_instruction_is_ignored(kind):
    rollout = _rollout(2)
    policy = build_policy(kind, ablate_instruction=True).eval()
    with torch.no_grad():
        red = policy.encode_instruction(["go to the red square"] * 2)
        blue = policy.encode_instruction(["go to the blue square"] * 2)
        out_red = policy.sequence(rollout.obs, red, rollout.prev_actions(), rollout.not_done)
        out_blue = policy.sequence(rollout.obs, blue, rollout.prev_actions(), rollout.not_done)
    assert torch.equal(out_red.logits, out_blue.logits)
    normal = build_policy(kind).eval()
    with torch.no_grad():
        a = normal.sequence(rollout.obs, normal.encode_instruction(["go to the red square"] * 2),
                            rollout.prev_actions(), rollout.not_done)
        b = normal.sequence(rollout.obs, normal.encode_instruction(["go to the blue square"] * 2),
                            rollout.prev_actions(), rollout.not_done)
    assert not torch.allclose(a.logits, b.logits)


def test_the_bump_sensor_tells_a_blocked_step_from_one_that_walked():
    rollout = _rollout(3)
    assert rollout.obs["blocked"].shape == rollout.not_done.shape
    flipped = {**rollout.obs, "blocked": 1 - rollout.obs["blocked"]}
    for bump, differs in ((True, True), (False, False)):
        policy = build_policy("cma", bump_sensor=bump).eval()
        with torch.no_grad():
            text = policy.encode_instruction(rollout.instructions)
            a = policy.sequence(rollout.obs, text, rollout.prev_actions(), rollout.not_done).logits
            b = policy.sequence(flipped, text, rollout.prev_actions(), rollout.not_done).logits
        assert torch.equal(a[0], b[0])  # an episode's first step has no previous action
        assert (not torch.allclose(a[1:], b[1:])) == differs
    policy = build_policy("cma").eval()
    unsensed = {k: v for k, v in rollout.obs.items() if k != "blocked"}
    with pytest.raises(UserError, match="policy.bump_sensor=true needs the environment's 'blocked'"):
        policy.sequence(unsensed, policy.encode_instruction(rollout.instructions), rollout.prev_actions(),
                        rollout.not_done)


def test_padding_of_instructions_changes_nothing():
    """Acting pads each env's instruction to the batch's longest: masked tokens must not count."""
    policy = build_policy("cma").eval()
    rollout = _rollout(1)
    with torch.no_grad():
        alone = policy.encode_instruction(["go to the red square"])
        padded = policy.encode_instruction(["go to the red square", "go to the red square to the red square"])
        out_alone = policy.sequence(rollout.obs, alone, rollout.prev_actions(), rollout.not_done)
        out_padded = policy.sequence(rollout.obs, (padded[0][:1], padded[1][:1]), rollout.prev_actions(),
                                     rollout.not_done)
    assert padded[0].shape[1] > alone[0].shape[1]
    assert torch.allclose(out_alone.logits, out_padded.logits, atol=1e-6)


def test_oracle_reaches_the_goal_and_stop_and_random_do_not():
    benchmark = TinyNav(val=24)
    oracle, _ = evaluate(OraclePolicy(4, 0), benchmark, "val")
    stop, stop_records = evaluate(StopPolicy(4, 0), benchmark, "val")
    rand, rand_records = evaluate(RandomPolicy(4, 0, [], seed=0), benchmark, "val")
    assert oracle["sr"] == 1.0
    assert stop["sr"] == 0.0 and all(r["steps"] == 1 for r in stop_records)
    assert rand["sr"] < 0.2
    assert 1.0 < sum(r["steps"] for r in rand_records) / len(rand_records) < 10.0  # ~4: STOP is 1 in 4


def test_random_is_random_under_greedy_decoding_and_repeats():
    a = RandomPolicy(4, 0, [], seed=7)
    b = RandomPolicy(4, 0, [], seed=7)
    draws_a = [int(a.step({}, None, None, None, torch.ones(64, dtype=torch.bool)).logits.argmax(-1)[i])
               for i in range(64)]
    draws_b = [int(b.step({}, None, None, None, torch.ones(64, dtype=torch.bool)).logits.argmax(-1)[i])
               for i in range(64)]
    assert draws_a == draws_b
    assert set(draws_a) == {0, 1, 2, 3}
    skewed = RandomPolicy(4, 0, [0.0, 1.0, 0.0, 0.0], seed=0)
    skewed_draws = skewed.step({}, None, None, None, torch.ones(32, dtype=torch.bool)).logits.argmax(-1)
    assert set(skewed_draws.tolist()) == {1}
    with pytest.raises(UserError, match="one per action"):
        RandomPolicy(4, 0, [0.5, 0.5], seed=0)


def test_baselines_work_on_81_actions_with_stop_last():
    benchmark = OmegaConf.create({"name": "blocks", "action_names": [f"B{i}" for i in range(80)] + ["STOP"]})
    stop = stop_index(benchmark)
    assert stop == 80
    done = torch.ones(3, dtype=torch.bool)
    assert StopPolicy(81, stop).step({}, None, None, None, done).logits.argmax(-1).tolist() == [80, 80, 80]
    expert = torch.tensor([5, -1, 80])
    oracle = OraclePolicy(81, stop).step({"expert_action": expert}, None, None, None, done)
    assert oracle.logits.argmax(-1).tolist() == [5, 80, 80]
    draws = RandomPolicy(81, stop, [], seed=0).step({}, None, None, None, torch.ones(500, dtype=torch.bool))
    assert len(set(draws.logits.argmax(-1).tolist())) > 60
    with pytest.raises(UserError, match="no STOP"):
        stop_index(OmegaConf.create({"name": "x", "action_names": ["A", "B"]}))


@pytest.mark.parametrize("kind", ["cma", "seq2seq"])
def test_padding_steps_are_not_encoded_and_change_nothing(kind):
    from vln.rollout import Rollout

    rollout = Rollout.cat(_rollout(4).split())
    assert not bool(rollout.valid.all())
    policy = build_policy(kind).eval()
    calls = []
    encoder = policy.visual_encoder
    original = encoder.forward
    encoder.forward = lambda obs: (calls.append(obs["rgb"].shape[0]), original(obs))[1]
    with torch.no_grad():
        instruction = policy.encode_instruction(rollout.instructions)
        full = policy.sequence(rollout.obs, instruction, rollout.prev_actions(), rollout.not_done)
        real = policy.sequence(rollout.obs, instruction, rollout.prev_actions(), rollout.not_done,
                               valid=rollout.valid)
    assert calls == [rollout.num_steps * rollout.num_episodes, int(rollout.valid.sum())]
    assert torch.allclose(full.logits[rollout.valid], real.logits[rollout.valid], atol=1e-6)
