"""Rollouts over gymnasium vector envs and evaluation: every autoreset mode, every episode once."""

from __future__ import annotations

import functools
import json

import gymnasium
import pytest
import torch
from agents_tiny import TinyNav, build_policy, one_thread
from gymnasium.vector import AutoresetMode

from vln.errors import UserError
from vln.evaluation import evaluate, evaluate_splits, write_rxr_predictions
from vln.plugins.policies.baselines import OraclePolicy
from vln.rollout import Rollout, collect, load_episodes, make_vector_env, run_episodes, save_episodes, spread

single_thread = pytest.fixture(autouse=True)(one_thread)


def _sync(benchmark, n, mode, split="train"):
    fns = [functools.partial(benchmark.make_env, split, rank=i, world=n, seed=i) for i in range(n)]
    return gymnasium.vector.SyncVectorEnv(fns, autoreset_mode=mode)


def _collect(envs, policy, n, **kw):
    try:
        return collect(policy, envs, n, generator=torch.Generator().manual_seed(0), seed=0, **kw)
    finally:
        envs.close()


def test_collect_shapes_masks_and_expert_labels():
    benchmark = TinyNav()
    r = _collect(make_vector_env(benchmark, "train", 2), OraclePolicy(4, 0), 5, beta=1.0)
    T, B = r.num_steps, r.num_episodes
    assert B == 5 and r.obs["rgb"].shape == (T, B, 9, 9, 3) and r.obs["rgb"].dtype == torch.uint8
    assert r.obs["depth"].dtype == torch.float32
    assert r.actions.shape == r.expert_actions.shape == r.rewards.shape == r.valid.shape == (T, B)
    lengths = r.lengths
    assert int(lengths.max()) == T
    for b in range(B):
        n = int(lengths[b])
        assert r.valid[:n, b].all() and not r.valid[n:, b].any()
        assert not r.not_done[0, b] and r.not_done[1:, b].all()
        assert torch.equal(r.actions[:n, b], r.expert_actions[:n, b])  # beta = 1: the expert acts
        assert int(r.actions[n - 1, b]) == 0  # ... and stops
        d = r.extras["geodesic_distance"][:n, b]
        assert bool((d[1:] <= d[:-1]).all())
        assert torch.isnan(r.extras["geodesic_distance"][n:, b]).all()
    assert [i["metrics"]["sr"] for i in r.infos] == [1.0] * B
    # columns are (sub-env, episode) ordered: env 0 plays train episodes 0, 2, 4; env 1 plays 1, 3
    assert [i["episode_id"] for i in r.infos] == ["t0", "t2", "t4", "t1", "t3"]
    assert r.instructions[1] == benchmark.episodes("train")[2].instruction


def _episodes(benchmark, n, **kw):
    envs = make_vector_env(benchmark, "train", 2)
    try:
        return [ep for _, _, ep in run_episodes(OraclePolicy(4, 0), envs, spread(n, 2), beta=1.0, seed=0,
                                                generator=torch.Generator().manual_seed(0), **kw)]
    finally:
        envs.close()


def test_detours_are_executed_recorded_and_labelled_by_the_expert():
    """A detour overrides the acting expert from the episode's second step; what was executed is
    what the episode records, and the labels stay the expert's (the way back)."""
    benchmark = TinyNav(max_steps=10)
    for ep in _episodes(benchmark, 4, detour=1.0, detours=[[2, 1, 1]]):
        actions, expert = ep.actions[:, 0].tolist(), ep.expert_actions[:, 0].tolist()
        assert len(actions) == 10 and ep.infos[-1]["metrics"]["sr"] == 0.0  # never the expert's STOP
        assert actions[0] == expert[0] and actions[1:] == ([2, 1, 1] * 3)[:9]
        assert actions != expert
    noisy = [_episodes(benchmark, 6, detour=0.3, detours=[[2, 1], [3, 1, 1]]) for _ in range(2)]
    assert [ep.actions.tolist() for ep in noisy[0]] == [ep.actions.tolist() for ep in noisy[1]]
    assert any(ep.actions.tolist() != ep.expert_actions.tolist() for ep in noisy[0])
    assert all(ep.actions.tolist() == ep.expert_actions.tolist() for ep in _episodes(benchmark, 6))


def test_episodes_mark_the_steps_the_policy_s_own_sample_was_executed():
    """``extras["own"]``, what a policy-gradient term reinforces: never the expert's or a detour's
    action, nor a greedy one; every sampled step where neither overrode it."""
    benchmark = TinyNav(max_steps=12)
    policy = build_policy("seq2seq").eval()

    def own(**kw):
        envs = make_vector_env(benchmark, "train", 2, asynchronous=False)
        try:
            r = Rollout.cat([ep for *_, ep in run_episodes(policy, envs, spread(6, 2), seed=0,
                                                           generator=torch.Generator().manual_seed(0), **kw)])
        finally:
            envs.close()
        return r.extras["own"][r.valid], r.actions[r.valid], r.expert_actions[r.valid]

    assert not own(beta=1.0)[0].any() and not own(deterministic=True)[0].any()
    assert own(beta=0.0)[0].all()
    mixed, actions, experts = own(beta=0.5)
    assert 0 < mixed.mean() < 1 and torch.equal(actions[mixed == 0], experts[mixed == 0])
    detoured, actions, _ = own(beta=0.0, detour=1.0, detours=[[3, 3]])
    assert 0 < detoured.mean() < 1 and (actions[detoured == 0] == 3).all()


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_every_autoreset_mode_gives_the_same_rollout(mode):
    """A greedy policy's episodes do not depend on how the vector env resets its sub-envs."""
    benchmark = TinyNav(max_steps=12)
    policy = build_policy("cma").eval()
    ref = _collect(_sync(benchmark, 2, AutoresetMode.NEXT_STEP), policy, 7, deterministic=True)
    other = _collect(_sync(benchmark, 2, mode), policy, 7, deterministic=True)
    assert torch.equal(ref.actions, other.actions) and torch.equal(ref.valid, other.valid)
    assert torch.equal(ref.obs["rgb"], other.obs["rgb"])
    assert [i["episode_id"] for i in ref.infos] == [i["episode_id"] for i in other.infos]
    assert [i["metrics"] for i in ref.infos] == [i["metrics"] for i in other.infos]


def test_async_envs_give_what_sync_envs_give():
    benchmark = TinyNav()
    policy = build_policy("cma").eval()
    sync = _collect(make_vector_env(benchmark, "train", 2, asynchronous=False), policy, 4)
    asyn = _collect(make_vector_env(benchmark, "train", 2, asynchronous=True), policy, 4)
    assert torch.equal(sync.actions, asyn.actions) and torch.equal(sync.obs["rgb"], asyn.obs["rgb"])


def test_instruction_is_encoded_once_per_episode():
    benchmark = TinyNav()
    policy = build_policy("seq2seq").eval()
    calls: list[int] = []
    encode = policy.encode_instruction
    policy.encode_instruction = lambda texts: (calls.append(len(texts)), encode(texts))[1]
    r = _collect(make_vector_env(benchmark, "train", 2, asynchronous=False), policy, 6)
    assert sum(calls) == 6 == r.num_episodes


def test_split_cat_and_files_round_trip(tmp_path):
    benchmark = TinyNav()
    r = _collect(make_vector_env(benchmark, "train", 1), OraclePolicy(4, 0), 4, beta=1.0)
    parts = r.split()
    assert [p.num_steps for p in parts] == r.lengths.tolist()
    again = Rollout.cat(parts)
    assert torch.equal(again.actions, r.actions) and torch.equal(again.obs["rgb"], r.obs["rgb"])
    save_episodes(tmp_path / "eps.safetensors", parts)
    loaded = load_episodes(tmp_path / "eps.safetensors")
    back = Rollout.cat(loaded)
    for field in ("actions", "expert_actions", "rewards", "not_done", "valid"):
        assert torch.equal(getattr(back, field), getattr(r, field)), field
    assert torch.equal(back.obs["depth"], r.obs["depth"])
    assert torch.allclose(back.extras["geodesic_distance"], r.extras["geodesic_distance"], equal_nan=True)
    assert back.instructions == r.instructions and back.infos == r.infos
    (tmp_path / "bad.safetensors").write_bytes(b"\x00" * 12)
    with pytest.raises(UserError, match="corrupt"):
        load_episodes(tmp_path / "bad.safetensors")


def test_evaluate_plays_every_episode_once_whatever_num_envs():
    benchmark = TinyNav(val=7)
    policy = build_policy("cma")
    one, rec_one = evaluate(policy, benchmark, "val", num_envs=1)
    three, rec_three = evaluate(policy, benchmark, "val", num_envs=3)
    in_process = evaluate(policy, benchmark, "val", num_envs=3, async_envs=False)
    assert [r["episode_id"] for r in rec_one] == [e.episode_id for e in benchmark.episodes("val")]
    assert rec_one == rec_three and one == three
    assert in_process == (three, rec_three)
    assert set(one) == {"sr", "ne", "pl"}
    assert set(rec_one[0]) == {"episode_id", "instruction_id", "metrics", "path", "steps"}
    assert policy.training  # evaluation restores the mode it found
    few, rec_few = evaluate(policy, benchmark, "val", num_envs=2, max_episodes=3)
    assert [r["episode_id"] for r in rec_few] == ["v0", "v1", "v2"]


@pytest.mark.parametrize("async_envs", [False, True])
def test_dealt_episodes_play_as_on_fixed_shards(async_envs):
    class Shards(TinyNav):
        plays_episode_index = False

    policy = OraclePolicy(4, 0)  # the expert's episodes, of many lengths: the shards end apart
    kwargs = {"num_envs": 3, "async_envs": async_envs}
    dealt, rec_dealt = evaluate(policy, TinyNav(val=11), "val", **kwargs)
    fixed, rec_fixed = evaluate(policy, Shards(val=11), "val", **kwargs)
    assert (dealt, rec_dealt) == (fixed, rec_fixed)
    assert [r["episode_id"] for r in rec_dealt] == [f"v{i}" for i in range(11)]
    assert len({r["steps"] for r in rec_dealt}) > 2
    envs = make_vector_env(TinyNav(val=11), "val", 3, asynchronous=async_envs,
                           autoreset_mode=AutoresetMode.DISABLED)
    try:
        episodes = run_episodes(policy, envs, [1, 1, 1], deck=iter(range(3, 11)))
        got = [(i, ep.infos[0].get("episode_index", i)) for i, _, ep in episodes]
    finally:
        envs.close()
    assert sorted(j for _, j in got) == list(range(11))
    assert any(j % 3 != i for i, j in got)  # an env that was free took an episode off its fixed shard


def test_a_sub_env_done_with_its_quota_takes_no_more_steps():
    benchmark = TinyNav()
    envs = make_vector_env(benchmark, "train", 2, asynchronous=False)
    try:
        played = [(i, ep.num_steps) for i, _, ep in run_episodes(OraclePolicy(4, 0), envs, [1, 4], beta=1.0)]
        taken = [env.unwrapped.steps_taken for env in envs.envs]
        again = [i for i, _, _ in run_episodes(OraclePolicy(4, 0), envs, [2, 1], beta=1.0)]  # reused envs
    finally:
        envs.close()
    assert [i for i, _ in played].count(1) == 4
    assert taken[0] == sum(n for i, n in played if i == 0) < taken[1]
    assert sorted(again) == [0, 0, 1]


def test_sampled_evaluation_repeats_with_its_seed():
    benchmark = TinyNav(val=6)
    policy = build_policy("seq2seq")
    a = evaluate(policy, benchmark, "val", deterministic=False, seed=4)[1]
    b = evaluate(policy, benchmark, "val", deterministic=False, seed=4)[1]
    c = evaluate(policy, benchmark, "val", deterministic=False, seed=5)[1]
    assert a == b and a != c


def test_splits_evaluated_in_worker_processes_give_what_one_process_gives():
    benchmark = TinyNav(train=9, val=7)
    policy = build_policy("seq2seq")
    kwargs = {"deterministic": False, "num_envs": 2, "async_envs": False}
    alone = evaluate_splits(policy, benchmark, ["val", "train"], processes=1, seed=3, **kwargs)
    workers = evaluate_splits(policy, benchmark, ["val", "train"], processes=2, seed=3, **kwargs)
    assert workers == alone
    assert [r["episode_id"] for r in workers[1][1]] == [e.episode_id for e in benchmark.episodes("train")]
    three = evaluate_splits(policy, benchmark, ["val", "train", "val"], processes=2, seed=3, max_episodes=4,
                            **kwargs)
    assert [len(records) for _, records in three] == [4, 4, 4] and three[0] == three[2]


def test_a_failing_split_in_a_worker_is_a_one_line_error():
    class Shuffling(TinyNav):
        plays_episode_index = False  # each env's shard in its shuffled order, not what is due

        def make_env(self, split, *, rank=0, world=1, seed=0, shuffle=False):
            return super().make_env(split, rank=rank, world=world, seed=seed, shuffle=split == "val")

    with pytest.raises(UserError, match="^eval val: .*was due"):
        evaluate_splits(OraclePolicy(4, 0), Shuffling(val=8), ["train", "val"], processes=2)


def test_evaluate_catches_an_env_that_skips_episodes():
    class Shuffling(TinyNav):
        def make_env(self, split, *, rank=0, world=1, seed=0, shuffle=False):
            return super().make_env(split, rank=rank, world=world, seed=seed, shuffle=True)

    with pytest.raises(UserError, match="was due"):
        evaluate(OraclePolicy(4, 0), Shuffling(val=8), "val")


def test_rxr_predictions_file(tmp_path):
    records = [{"instruction_id": "12", "path": [[0.0, 0.0, 1.0]]},
               {"instruction_id": "3", "path": [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]},
               {"instruction_id": "7", "path": None}]
    assert write_rxr_predictions(records, tmp_path / "p.jsonl") == 2
    lines = [json.loads(x) for x in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert lines == [{"instruction_id": 3, "path": [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]},
                     {"instruction_id": 12, "path": [[0.0, 0.0, 1.0]]}]
