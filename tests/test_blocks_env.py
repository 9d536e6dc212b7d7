"""The blocks env: gymnasium contract, rewards and shaping on hand-made states, the corpus figures."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from blocks_helpers import DATA, SIDE, episode, needs_data
from gymnasium.utils.env_checker import check_env

from vln.errors import UserError
from vln.metrics import distance_error as metric_distance_error
from vln.plugins.envs.blocks import BlocksConfig
from vln.plugins.envs.blocks import world as W
from vln.plugins.envs.blocks.data import load_split
from vln.plugins.envs.blocks.env import GYM_ID, NUM_ACTIONS, STOP, BlocksBenchmark, BlocksEnv

NORTH0, SOUTH0, EAST0, WEST0 = (W.action_of(0, d) for d in range(4))


def _env(*episodes, **config) -> BlocksEnv:
    return BlocksEnv("dev", config=BlocksConfig(**config), episodes=list(episodes))


def _simple(**config) -> BlocksEnv:
    """Block 0 must go 0.3 north; block 1 is far away."""
    return _env(episode([[0.0, 0.0], [-0.8, -0.8]], [[0.3, 0.0], [-0.8, -0.8]]), **config)


def test_spaces_and_gymnasium_check_env():
    env = _simple()
    check_env(env, skip_render_check=False)
    obs, info = env.reset(seed=0)
    assert obs["rgb"].shape == (5, 120, 120, 3) and obs["rgb"].dtype == np.uint8
    assert not obs["rgb"][:4].any(), "history before the episode is blank"
    assert env.action_space.n == NUM_ACTIONS == 81 and STOP == 80
    assert set(info) >= {"expert_action", "geodesic_distance", "distance_error", "episode_id",
                         "instruction_id"}
    np.testing.assert_allclose(obs["blocks"][:2, :2], [[0.0, 0.0], [-0.8, -0.8]])
    assert obs["blocks"][:2, 2].tolist() == [1.0, 1.0] and not obs["blocks"][2:].any()


@needs_data
def test_gymnasium_make_registers_the_env():
    env = gymnasium.make(GYM_ID)
    obs, info = env.reset(seed=1)
    assert info["episode_id"] and obs["instruction"]
    assert GYM_ID in gymnasium.registry


def test_the_frame_history_shifts_by_one_each_step():
    env = _simple()
    obs0, _ = env.reset()
    obs1, *_ = env.step(NORTH0)
    np.testing.assert_array_equal(obs1["rgb"][3], obs0["rgb"][4])
    assert not np.array_equal(obs1["rgb"][4], obs0["rgb"][4])  # the block moved in the image


def test_full_reward_on_the_demonstration():
    env = _simple()
    env.reset()
    assert env.demo_actions == [NORTH0] * 3 + [STOP]
    _, r, *_ , info = env.step(NORTH0)
    terms = info["reward_terms"]
    assert terms["base"] == pytest.approx(-0.02)
    assert terms["f1"] == pytest.approx(0.1 / SIDE)  # phi1 = -distance error rises by one step
    assert terms["f2"] == pytest.approx(1.0 - (-0.02))  # followed the demonstration; phi2 before: -delta_f
    assert r == pytest.approx(sum(terms.values()))
    _, _, *_, info = env.step(NORTH0)
    assert info["reward_terms"]["f2"] == pytest.approx(0.0)  # 1 - 1: the look-back term
    env.step(NORTH0)
    _, r, terminated, truncated, info = env.step(STOP)
    assert terminated and not truncated
    assert info["reward_terms"] == pytest.approx({"base": 1.0, "f1": 0.0, "f2": 0.0})
    assert info["metrics"]["distance_error"] == pytest.approx(0.0, abs=1e-9)


def test_f1_telescopes_over_an_episode():
    env = _simple(reward_shaping="f1")
    env.reset()
    start = env.positions.copy()
    rng = np.random.default_rng(3)
    f1 = 0.0
    done = False
    while not done:
        _, _, terminated, truncated, info = env.step(int(rng.choice([NORTH0, SOUTH0, EAST0, WEST0, 5])))
        f1 += info["reward_terms"]["f1"]
        done = terminated or truncated
    goal = env.episode.goal
    expected = W.distance_error(start, goal, SIDE) - W.distance_error(env.positions, goal, SIDE)
    assert f1 == pytest.approx(expected)
    assert truncated and env.t == 40


def test_f2_looks_back_at_the_previous_action():
    env = _simple(reward_shaping="f2")
    env.reset()
    steps = [(EAST0, -0.02), (NORTH0, 1.0), (NORTH0, 1.0), (WEST0, -0.02)]
    previous = -0.02
    for action, phi2 in steps:
        _, r, *_, info = env.step(action)
        # on the demonstration's path (within a block length of its points) following it gives 1
        assert info["reward_terms"]["f2"] == pytest.approx(phi2 - previous)
        assert r == pytest.approx(-0.02 + phi2 - previous)
        previous = phi2


def test_f2_rewards_the_demonstration_action_near_its_path_only():
    env = _simple()
    env.reset()
    assert env.demonstration_potential(np.array([0.1, 0.12]), NORTH0) == 1.0  # within a block length
    assert env.demonstration_potential(np.array([0.1, 0.2]), NORTH0) == -0.02  # too far from the path
    assert env.demonstration_potential(np.array([0.3, 0.0]), STOP) == 1.0  # STOP at its end
    assert env.demonstration_potential(np.array([0.3, 0.0]), NORTH0) == -0.02


def test_failed_moves_cost_one_and_change_nothing():
    env = _env(episode([[0.0, 0.0], [0.25, 0.0]], [[0.0, 0.5], [0.25, 0.0]]))
    env.reset()
    before = env.positions.copy()
    phi2 = env.phi2_prev
    for action in (NORTH0, W.action_of(7, 0)):  # into block 1; a block that is not on the table
        _, r, terminated, truncated, info = env.step(action)
        assert info["failed"] and r == -1.0 and not (terminated or truncated)
        assert info["reward_terms"] == {"base": -1.0, "f1": 0.0, "f2": 0.0}
        np.testing.assert_array_equal(env.positions, before)
        assert env.phi2_prev == phi2
    assert env.t == 2  # failed moves count toward the horizon


@pytest.mark.parametrize("shaping, f1, f2",
                         [("none", False, False), ("f1", True, False), ("f2", False, True)])
def test_shaping_options(shaping, f1, f2):
    env = _simple(reward_shaping=shaping)
    env.reset()
    _, r, *_, info = env.step(NORTH0)
    assert (info["reward_terms"]["f1"] != 0.0) == f1 and (info["reward_terms"]["f2"] != 0.0) == f2
    assert r == pytest.approx(sum(info["reward_terms"].values()))


def test_stop_far_from_the_goal_is_minus_one():
    env = _simple()
    env.reset()
    _, r, terminated, _, info = env.step(STOP)
    assert terminated and info["reward_terms"]["base"] == -1.0
    assert info["metrics"]["distance_error"] == pytest.approx(0.3 / SIDE)
    assert info["path"] == [[0.0, 0.1, 0.0], [0.0, 0.1, 0.0]]


def test_expert_follows_the_demonstration_then_recovers():
    env = _simple()
    _, info = env.reset()
    assert info["expert_action"] == NORTH0 and info["geodesic_distance"] == pytest.approx(0.3)
    _, _, _, _, info = env.step(WEST0)  # off the demonstration
    assert info["expert_action"] in (EAST0, NORTH0)
    _, _, _, _, info = env.step(EAST0)
    assert info["expert_action"] == NORTH0


def test_cycles_over_its_shard_and_reseeds():
    eps = [episode([[0.0, 0.0]], [[0.1, 0.0]], eid=f"e{i}") for i in range(5)]
    env = BlocksEnv("dev", episodes=eps, rank=1, world=2)
    ids = [env.reset()[1]["episode_id"] for _ in range(3)]
    assert ids == ["e1", "e3", "e1"]
    shuffled = BlocksEnv("dev", episodes=eps, shuffle=True, seed=4)
    first = [shuffled.reset()[1]["episode_id"] for _ in range(5)]
    again = [shuffled.reset(seed=4)[1]["episode_id"]] + [shuffled.reset()[1]["episode_id"] for _ in range(4)]
    assert sorted(first) == [f"e{i}" for i in range(5)] and again == first
    assert env.reset(options={"episode_id": "e3"})[1]["episode_id"] == "e3"
    with pytest.raises(UserError, match="no episode 'e0'"):
        env.reset(options={"episode_id": "e0"})


def test_bad_config_is_a_user_error():
    with pytest.raises(UserError, match="reward_shaping"):
        BlocksBenchmark({"reward_shaping": "both"})
    with pytest.raises(UserError, match="unknown blocks split"):
        BlocksBenchmark({"eval_splits": ["val"]})


# -------------------------------------------------------------------- the corpus (real data)

@needs_data
def test_stop_gives_the_published_distance_errors_exactly():
    for split, (mean, median) in {"dev": (5.93, 5.69), "test": (6.23, 6.12)}.items():
        errors = [W.distance_error(e.start, e.goal, e.side_length) for e in load_split(DATA, split)]
        assert (round(float(np.mean(errors)), 2), round(float(np.median(errors)), 2)) == (mean, median)
    # and the env's STOP reports the same, through the shared metric
    env = BlocksBenchmark({"data_dir": str(DATA)}).make_env("dev")
    for _ in range(5):
        env.reset()
        ep = env.episode
        *_, info = env.step(STOP)
        xyz = lambda p: np.c_[p[:, 0], np.zeros(len(p)), p[:, 1]]  # noqa: E731
        assert info["metrics"]["distance_error"] == pytest.approx(
            metric_distance_error(xyz(ep.start), xyz(ep.goal), ep.side_length))


@needs_data
def test_episode_counts_of_the_a0_notes():
    counts = {s: len(load_split(DATA, s)) for s in ("train", "dev", "test")}
    assert counts == {"train": 11871, "dev": 1719, "test": 3177}
    digit = len(load_split(DATA, "dev", "digit"))
    assert 0 < digit < 1719 and digit + len(load_split(DATA, "dev", "logo")) == 1719


def _replayed_demonstrations(episodes) -> list[float]:
    errors = []
    for ep in episodes:
        rules = W.Rules(ep.side_length)
        moves, _ = W.demonstration(ep.start, ep.goal, ep.block, rules, max_moves=39)
        positions = ep.start
        for a in moves:
            positions = W.try_move(positions, a // 4, a % 4, rules)
        errors.append(W.distance_error(positions, ep.goal, ep.side_length))
    return errors


@needs_data
def test_demonstrations_replayed_on_a_dev_sample():
    errors = _replayed_demonstrations(load_split(DATA, "dev")[::8])
    assert 0.27 < np.mean(errors) < 0.45 and 0.22 < np.median(errors) < 0.38


@needs_data
@pytest.mark.slow
def test_demonstrations_replayed_on_dev_match_the_paper():
    errors = _replayed_demonstrations(load_split(DATA, "dev"))
    assert np.mean(errors) == pytest.approx(0.35, abs=0.01)  # the paper: 0.35 / 0.30
    assert np.median(errors) == pytest.approx(0.30, abs=0.01)


def _random_errors(episodes: int) -> list[float]:
    env = BlocksBenchmark({"data_dir": str(DATA)}).make_env("dev", shuffle=True, seed=0)
    rng = np.random.default_rng(0)
    errors = []
    for _ in range(episodes):
        env.reset()
        done = False
        while not done:
            *_, terminated, truncated, info = env.step(int(rng.integers(NUM_ACTIONS)))
            done = terminated or truncated
        errors.append(info["metrics"]["distance_error"])
    return errors


@needs_data
def test_random_actions_on_a_dev_sample():
    assert 10.0 < np.mean(_random_errors(20)) < 20.0


@needs_data
@pytest.mark.slow
def test_random_actions_on_dev_are_near_the_paper():
    assert np.mean(_random_errors(300)) == pytest.approx(15.3, abs=1.0)  # the paper: 15.3 / 15.70
