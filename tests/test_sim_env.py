"""The gymnasium env: checker, vector envs, episode cycling, expert/STOP agents, registration."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from sim_helpers import simple_room_dataset

from vln.errors import UserError
from vln.evaluation import evaluate
from vln.plugins.envs.vlnce import VLNCEConfig, make_benchmark, register_envs
from vln.plugins.envs.vlnce.benchmark import VLNCEBenchmark
from vln.plugins.envs.vlnce.config import SimSettings
from vln.plugins.envs.vlnce.env import ENV_ID, VLNCEEnv
from vln.plugins.policies.baselines import OraclePolicy, RandomPolicy

SMALL = SimSettings.from_preset("r2r", rgb_size=(32, 32), depth_size=(24, 24))


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    splits = {"train": 5, "val_seen": 4}
    episodes_dir, scenes_dir = simple_room_dataset(tmp_path_factory.mktemp("r2r"), splits)
    return VLNCEBenchmark(episodes_dir, scenes_dir, settings=SMALL, eval_splits=("val_seen",))


def _play(env, policy, seed=None):
    obs, info = env.reset(seed=seed)
    while True:
        obs, reward, terminated, truncated, info = env.step(policy(info))
        if terminated or truncated:
            return info


def test_check_env_and_observation_contract(bench):
    env = bench.make_env("train", render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    obs, info = env.reset(seed=3)
    assert obs["rgb"].shape == (32, 32, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (24, 24, 1) and obs["depth"].dtype == np.float32
    assert obs["instruction"] == bench.episodes("train")[0].instruction
    assert obs["blocked"] == 0
    assert set(info) == {"expert_action", "geodesic_distance", "episode_id", "instruction_id"}
    top = env.render()
    assert top.dtype == np.uint8 and top.ndim == 3 and top.shape[2] == 3


def test_expert_succeeds_and_stop_fails(bench):
    env = bench.make_env("val_seen")
    for ep in bench.episodes("val_seen"):
        info = _play(env, lambda i: i["expert_action"])
        assert info["episode_id"] == ep.episode_id
        m = info["metrics"]
        assert m["sr"] == 1.0 and m["spl"] > 0.8 and m["ndtw"] > 0.8 and m["ne"] <= 0.5
        assert len(info["path"]) == info["steps"] + 1
    far = [ep for ep in bench.episodes("train") if ep.geodesic_distance > 3.0]
    assert far
    stop = bench.make_env("train")
    for ep in far:
        index = bench.episodes("train").index(ep)
        stop.reset(options={"episode_index": index})
        *_, terminated, _, info = stop.step(0)
        assert terminated and info["metrics"]["sr"] == 0.0 and info["episode_id"] == ep.episode_id


def test_blocked_says_a_forward_step_did_not_walk(bench):
    """The bump sensor: 1 after a MOVE_FORWARD that moved less than half a step (into a wall, or
    sliding a few centimetres along it), 0 after one that walked and after every other action."""
    env = bench.make_env("train")
    env.reset(seed=0)
    seen = []
    for _ in range(120):  # straight ahead until the room's wall, then on into it
        before = env.sim.state.position.copy()
        obs, *_ = env.step(1)
        moved = float(np.hypot(*(env.sim.state.position - before)[[0, 2]]))
        seen.append((moved, int(obs["blocked"])))
    assert all(blocked == (moved < SMALL.forward_step / 2) for moved, blocked in seen)
    assert seen[0][1] == 0 and seen[-1] == (0.0, 1)
    obs, *_ = env.step(2)
    assert obs["blocked"] == 0


def test_evaluation_skips_the_expert_where_the_policy_does_not_read_it(bench):
    """The expert's path search is a third of an evaluation step; without it, the same actions
    must give the same episode, and the oracle (which reads it) must still get it."""
    actions = [1, 1, 2, 1, 3, 1, 1, 0]
    ends = []
    for expert in (True, False):
        env = bench.make_env("val_seen")
        env.compute_expert = expert
        _, info = env.reset(seed=0)
        assert ("expert_action" in info) == expert
        for action in actions:
            *_, terminated, _, info = env.step(action)
            assert ("expert_action" in info) == expert
        assert terminated
        ends.append((info["metrics"], info["path"]))
    assert ends[0] == ends[1]

    made = []

    class Watched(VLNCEBenchmark):
        def make_env(self, split, **kwargs):
            made.append(super().make_env(split, **kwargs))
            return made[-1]

    watched = Watched(bench.episodes_dir, bench.scenes_dir, settings=SMALL, eval_splits=("val_seen",))
    oracle, _ = evaluate(OraclePolicy(4, 0), watched, "val_seen", num_envs=2, async_envs=False)
    assert oracle["sr"] == 1.0 and all(env.compute_expert for env in made)
    made.clear()
    evaluate(RandomPolicy(4, 0, [], seed=0), watched, "val_seen", num_envs=2, async_envs=False)
    assert made and not any(env.compute_expert for env in made)


def test_the_ndtw_reward_sums_to_the_episode_s_ndtw_gained(bench):
    """``env.reward=ndtw``: each step pays what it added to the path's nDTW, so an episode pays its
    nDTW less that of standing at the start, and a successful STOP the success reward; the
    expert's steps pay, walking back from the goal costs."""
    settings = SimSettings.from_preset("r2r", rgb_size=(8, 8), depth_size=(8, 8), reward="ndtw")
    env = VLNCEEnv(bench.episodes("val_seen"), settings)
    for walk_back in (False, True):
        _, info = env.reset(seed=0)
        start = env.ndtw.value
        expert, back = [], []
        while info["expert_action"] != 0:
            _, reward, *_, info = env.step(info["expert_action"])
            expert.append(reward)
        for action in [2] * 12 + [1] * 10 if walk_back else []:
            _, reward, *_, info = env.step(action)
            back.append(reward)
        _, stop, terminated, _, info = env.step(0)
        assert terminated and stop == settings.success_reward * info["metrics"]["sr"]
        assert math.isclose(sum(expert + back), info["metrics"]["ndtw"] - start, abs_tol=1e-9)
        assert sum(expert) > 0.3
        assert not back or (min(back) < 0 and sum(back) < -0.05)
    with pytest.raises(UserError, match="unknown env.reward 'spl'; available: distance, ndtw"):
        SimSettings.from_preset("r2r", reward="spl")


def test_truncation_at_max_steps(bench):
    settings = SimSettings.from_preset("r2r", rgb_size=(8, 8), depth_size=(8, 8), max_steps=7)
    env = VLNCEEnv(bench.episodes("train"), settings)
    info = _play(env, lambda i: 2)  # turn forever
    assert info["steps"] == 7 and info["metrics"]["sr"] == 0.0 and info["metrics"]["pl"] == 0.0


def test_cycling_sharding_and_seeds(bench):
    ids = [e.episode_id for e in bench.episodes("train")]
    env = bench.make_env("train", rank=1, world=2)
    seen = [env.reset(seed=0)[1]["episode_id"]] + [env.reset()[1]["episode_id"] for _ in range(3)]
    assert seen == [ids[1], ids[3], ids[1], ids[3]]
    shuffled = bench.make_env("train", seed=5, shuffle=True)
    first = [shuffled.reset(seed=5)[1]["episode_id"]] + [shuffled.reset()[1]["episode_id"] for _ in range(4)]
    assert sorted(first) == sorted(ids)
    again = [shuffled.reset(seed=5)[1]["episode_id"]] + [shuffled.reset()[1]["episode_id"] for _ in range(4)]
    assert again == first


@pytest.mark.parametrize("vector", ["sync", "async"])
def test_vector_envs_batch_the_instruction(bench, vector):
    fns = [lambda r=r: bench.make_env("train", rank=r, world=2) for r in range(2)]
    # gymnasium 1.4's shared-memory path returns Text observations as blank strings (the workers'
    # writes never show up), so instructions only survive AsyncVectorEnv with shared_memory=False.
    if vector == "sync":
        envs = gymnasium.vector.SyncVectorEnv(fns)
    else:
        envs = gymnasium.vector.AsyncVectorEnv(fns, shared_memory=False)
    try:
        obs, infos = envs.reset(seed=0)
        assert obs["rgb"].shape == (2, 32, 32, 3) and obs["depth"].shape == (2, 24, 24, 1)
        assert isinstance(obs["instruction"], tuple) and len(obs["instruction"]) == 2
        assert list(obs["instruction"]) == [e.instruction for e in bench.episodes("train")[:2]]
        for _ in range(3):
            obs, rewards, term, trunc, infos = envs.step(np.asarray(infos["expert_action"]))
        assert infos["geodesic_distance"].shape == (2,)
    finally:
        envs.close()


def test_gymnasium_make_and_plugin_registration(bench):
    env = gymnasium.make(ENV_ID, episodes=bench.episodes("train"), settings=SMALL)
    obs, _ = env.reset(seed=0)
    assert obs["rgb"].shape == (32, 32, 3)
    env = gymnasium.make(ENV_ID, episodes_dir=bench.episodes_dir, scenes_dir=bench.scenes_dir,
                         split="val_seen", settings=SMALL)
    assert env.reset(seed=0)[1]["episode_id"] == bench.episodes("val_seen")[0].episode_id

    registered = {}
    register_envs(lambda name, factory, config: registered.setdefault(name, (factory, config)))
    factory, config = registered["vlnce"]
    assert config is VLNCEConfig and factory is make_benchmark
    from omegaconf import OmegaConf

    cfg = OmegaConf.structured(VLNCEConfig(data_root=str(bench.episodes_dir.parent),
                                           episodes_dir=bench.episodes_dir.name, scenes_dir="scenes",
                                           resolution=16, eval_splits=["val_seen"], success_reward=1.0))
    built = factory(cfg, seed=0, data_dir=bench.episodes_dir.parent)
    assert built.settings.rgb_size == (16, 16) and built.settings.turn_angle == 15.0
    assert built.settings.success_reward == 1.0
    assert built.make_env("val_seen").reset(seed=0)[0]["rgb"].shape == (16, 16, 3)
    assert built.action_names == ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT")
    rxr = SimSettings.from_preset("rxr")
    assert (rxr.rgb_size, rxr.hfov, rxr.turn_angle, rxr.allow_sliding, rxr.num_actions) == ((480, 640), 79.0,
                                                                                            30.0, False, 6)
