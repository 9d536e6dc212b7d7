"""The Misra agent (factored action distribution, initialisation, step == sequence) and the
oracle-planner policy (predict once, then the A* executes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from agents_tiny import TinyNav, one_thread
from blocks_helpers import SIDE, episode, hand_benchmark, hand_episodes
from omegaconf import OmegaConf

from vln.errors import UserError
from vln.plugins.envs.blocks import world as W
from vln.plugins.envs.blocks.env import STOP
from vln.plugins.policies import MisraConfig, OraclePlannerConfig
from vln.plugins.policies.misra import (
    build_vocabulary,
    factory,
    oracle_planner_factory,
    standardize,
    tokenize,
)

single_thread = pytest.fixture(autouse=True)(one_thread)


def _policy(head: str = "factored", image_size: int = 64):
    torch.manual_seed(0)
    bench = hand_benchmark(hand_episodes(), image_size=image_size)
    return factory(OmegaConf.structured(MisraConfig(head=head)), benchmark=bench), bench


def _batch(bench, n: int = 3):
    env = bench.make_env("train")
    obs = [env.reset()[0] for _ in range(n)]
    return {"rgb": torch.from_numpy(np.stack([o["rgb"] for o in obs]))}, [o["instruction"] for o in obs]


def test_sizes_of_the_paper():
    policy, _ = _policy(image_size=120)
    enc = policy.encoder
    assert [m.out_channels for m in enc.cnn if isinstance(m, torch.nn.Conv2d)] == [32, 32, 32]
    assert [m.kernel_size for m in enc.cnn if isinstance(m, torch.nn.Conv2d)] == [(8, 8), (8, 8), (4, 4)]
    assert enc.image_linear.in_features == 512 and enc.image_linear.out_features == 200
    assert enc.embedding.embedding_dim == 150 and enc.lstm.hidden_size == 250
    assert tuple(enc.w1.weight.shape) == (120, 506)
    assert policy.block_head.out_features == 20 and policy.direction_head.out_features == 5
    assert (policy.num_actions, policy.belief_size, policy.visual_size) == (81, 120, 200)


def test_initialisation_of_appendix_c2():
    policy, _ = _policy(image_size=120)
    enc = policy.encoder
    conv = enc.cnn[0].weight
    assert conv.std().item() == pytest.approx(0.005 * 0.88, rel=0.1)  # truncated at 2 std
    assert conv.abs().max().item() <= 0.01 + 1e-9
    assert enc.w1.weight.std().item() == pytest.approx(0.01, rel=0.1)
    assert enc.block_embedding.weight.std().item() == pytest.approx(0.001, rel=0.3)
    assert not enc.embedding.weight[:2].any()
    assert enc.embedding.weight[2:].std().item() == pytest.approx(1, rel=0.1)
    h = enc.lstm.hidden_size
    assert (enc.lstm.bias_ih_l0[h:2 * h] == 1).all() and not enc.lstm.bias_hh_l0.any()


def test_pi_is_the_product_of_block_and_direction_probabilities():
    policy, bench = _policy()
    obs, texts = _batch(bench)
    instruction = policy.encode_instruction(texts)
    out = policy.step(obs, instruction, policy.initial_state(3), torch.zeros(3, dtype=torch.long),
                      torch.zeros(3, dtype=torch.bool))
    p = out.logits.exp()
    assert p.shape == (3, 81)
    torch.testing.assert_close(p.sum(-1), torch.ones(3))
    pb, pd = out.extras["block_log_probs"].exp(), out.extras["direction_log_probs"].exp()
    torch.testing.assert_close(p[:, W.action_of(7, 2)], pb[:, 7] * pd[:, 2])
    torch.testing.assert_close(p[:, STOP], pd[:, 4])
    assert out.belief.shape == (3, 120) and out.visual.shape == (3, 200)


def test_sequence_computes_what_step_does_and_skips_padding():
    policy, bench = _policy()
    obs, texts = _batch(bench, 2)
    instruction = policy.encode_instruction(texts)
    T = 3
    seq_obs = {"rgb": obs["rgb"].unsqueeze(0).expand(T, -1, -1, -1, -1, -1)}
    prev = torch.tensor([[0, 0], [5, STOP], [6, 3]])
    not_done = torch.tensor([[False, False], [True, True], [True, True]])
    valid = torch.tensor([[True, True], [True, True], [True, False]])
    out = policy.sequence(seq_obs, instruction, prev, not_done, valid=valid)
    for t in range(T):
        step = policy.step(obs, instruction, None, prev[t], not_done[t])
        keep = valid[t]
        torch.testing.assert_close(out.logits[t][keep], step.logits[keep])
    assert not out.logits[2, 1].any()  # padding is not computed
    # the previous action is embedded as (direction, block); "none yet" is its own pair
    enc = policy.encoder
    emb = enc.embed_previous(torch.tensor([0, 0, STOP, W.action_of(6, 3)]),
                             torch.tensor([False, True, True, True]))
    d, b = enc.direction_embedding.weight, enc.block_embedding.weight
    torch.testing.assert_close(emb, torch.stack([torch.cat([d[5], b[20]]), torch.cat([d[0], b[0]]),
                                                 torch.cat([d[4], b[20]]), torch.cat([d[3], b[6]])]))


def test_q_head_gives_81_free_values():
    policy, bench = _policy(head="q")
    obs, texts = _batch(bench, 2)
    out = policy.step(obs, policy.encode_instruction(texts), None, torch.zeros(2, dtype=torch.long),
                      torch.zeros(2, dtype=torch.bool))
    assert out.logits.shape == (2, 81) and not torch.allclose(out.logits.exp().sum(-1), torch.ones(2))


def test_standardize_matches_tf_per_image_standardization():
    x = torch.rand(4, 6, 6, 15) * 255
    y = standardize(x)
    torch.testing.assert_close(y.flatten(1).mean(1), torch.zeros(4), atol=1e-5, rtol=0)
    torch.testing.assert_close(y.flatten(1).std(1, unbiased=False), torch.ones(4))
    assert not standardize(torch.zeros(2, 3, 3, 3)).any()  # a blank stack stays finite


def test_vocabulary_and_checkpoint_guard():
    assert tokenize("Move block 12, left!") == ["move", "block", "12", ",", "left", "!"]
    vocab = build_vocabulary(["a b b", "b c"])
    assert vocab[:3] == ["<pad>", "<unk>", "b"] and set(vocab) == {"<pad>", "<unk>", "a", "b", "c"}
    policy, _ = _policy()
    state = policy.state_dict()
    zebra = hand_benchmark([episode([[0.0, 0.0]], [[0.1, 0.0]], text="zebra")], image_size=64)
    other = factory(OmegaConf.structured(MisraConfig()), benchmark=zebra)
    with pytest.raises(UserError, match="vocabulary differs"):
        other.load_state_dict(state)
    policy.load_state_dict(state)


def test_misra_needs_the_blocks_env():
    with pytest.raises(UserError, match="env=blocks"):
        factory(OmegaConf.structured(MisraConfig()), benchmark=TinyNav())


def test_oracle_planner_executes_its_prediction():
    ep = episode([[0.0, 0.0], [0.6, 0.6]], [[0.0, 0.3], [0.6, 0.6]], text="move block 1 left")
    bench = hand_benchmark([ep], image_size=64)
    torch.manual_seed(0)
    policy = oracle_planner_factory(OmegaConf.structured(OraclePlannerConfig()), benchmark=bench)
    with torch.no_grad():  # make the heads predict block 0 at (0, 0.3) whatever the input
        policy.block_head.weight.zero_()
        policy.block_head.bias.copy_(torch.arange(20, 0, -1).float())
        policy.target_head.weight.zero_()
        policy.target_head.bias.copy_(torch.tensor([0.0, 0.3]))
    env = bench.make_env("dev")
    obs, _ = env.reset()
    instruction = policy.encode_instruction([obs["instruction"]])
    state, prev, not_done, actions = policy.initial_state(1), torch.zeros(1, dtype=torch.long), False, []
    done = False
    while not done:
        tensors = {k: torch.from_numpy(np.asarray(v)[None]) for k, v in obs.items() if k != "instruction"}
        out = policy.step(tensors, instruction, state, prev, torch.tensor([not_done]))
        action = int(out.logits.argmax(-1))
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        state, prev, not_done, done = out.state, torch.tensor([action]), True, terminated or truncated
    assert actions == [W.action_of(0, 3)] * 3 + [STOP]
    assert info["metrics"]["distance_error"] == pytest.approx(0.0, abs=1e-9)
    assert SIDE > 0
