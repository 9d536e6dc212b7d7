"""The circling stop: odometry from the executed actions; in evaluation, STOP once the agent circles."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from agents_tiny import ACTIONS, TinyNav, one_thread
from omegaconf import OmegaConf
from sim_helpers import box_house

from vln.circling import CirclingStop, from_config
from vln.errors import UserError
from vln.evaluation import evaluate
from vln.interfaces import PolicyOutput
from vln.plugins.envs.vlnce.simulator import SceneSpec, Simulator, load_scene

single_thread = pytest.fixture(autouse=True)(one_thread)
STOP, FORWARD, LEFT, RIGHT = range(4)


def _rule(moves: int = 8, radius: float = 1.0, step: float = 0.25, angle: float = 15.0) -> CirclingStop:
    return CirclingStop(moves, radius, action_names=ACTIONS, forward_step=step, turn_angle=angle)


def _play(rule: CirclingStop, actions: list[int], blocked: list[int] | None = None) -> list[bool]:
    """Feed one episode's executed actions; per step, whether the rule says it is circling."""
    state = rule.initial_state(1, "cpu")
    blocked = blocked or [0] * len(actions)
    out = []
    for t, (a, b) in enumerate(zip(actions, blocked, strict=True)):
        state, circling = rule.update(state, torch.tensor([a]), torch.tensor([b]), torch.tensor([t > 0]))
        out.append(bool(circling[0]))
    return out


def test_a_loop_fires_a_straight_walk_and_a_look_around_do_not():
    rule = _rule(moves=24, radius=2.0)
    # a circle of 1.91 m across: one step forward and one 15° turn, 24 times round
    circle = _play(rule, [STOP] + [FORWARD, LEFT] * 30)
    assert circle.index(True) == 2 * 25 - 1  # the 25th step forward: the 24 before it all within 2 m
    assert not any(_play(rule, [STOP] + [FORWARD] * 100))  # 25 m straight on
    assert not any(_play(rule, [STOP] + [LEFT] * 100 + [RIGHT] * 100))  # turning on the spot
    # held by a wall: blocked steps forward in a row are all at the same spot
    held = _play(rule, [STOP] + [FORWARD] * 25, [0] + [1] * 25)
    assert held == [False] * 25 + [True]


def test_a_new_episode_starts_the_odometry_from_zero():
    rule = _rule(moves=4, radius=2.0)
    state = rule.initial_state(2, "cpu")
    for _ in range(5):  # both sub-envs walk 1.25 m
        state, _ = rule.update(state, torch.tensor([FORWARD, FORWARD]), torch.tensor([0, 0]),
                               torch.tensor([True, True]))
    state, circling = rule.update(state, torch.tensor([FORWARD, FORWARD]), torch.tensor([0, 0]),
                                  torch.tensor([True, False]))
    assert state["pose"][1].tolist() == [0.0, 0.0, 0.0]
    assert torch.isnan(state["trail"][1]).all()
    assert state["pose"][0, :2].norm().item() == pytest.approx(1.5)
    assert circling.tolist() == [True, False]  # 1.5 m in six steps: the last five within 2 m


def test_odometry_follows_the_simulator_where_nothing_is_in_the_way(tmp_path):
    path = tmp_path / "house.glb"
    box_house().save(path)
    sim = Simulator(load_scene(SceneSpec(str(path), "y")), turn_angle=15)
    start = np.array([-2.5, 0.0, 0.5])
    sim.reset(start, 0.0)
    rule = _rule(moves=1000)
    state = rule.initial_state(1, "cpu")
    walk = [STOP, *[FORWARD] * 4, *[LEFT] * 6, *[FORWARD] * 4, *[RIGHT] * 3, *[FORWARD] * 2, *[RIGHT] * 9,
            *[FORWARD] * 6, LEFT, LEFT, FORWARD, FORWARD, FORWARD]
    for t, action in enumerate(walk):
        assert not (sim.step(action) if t else False)  # the walk stays clear of walls and furniture
        state, _ = rule.update(state, torch.tensor([action]), torch.tensor([0]), torch.tensor([t > 0]))
        true = (sim.state.position - start)[[0, 2]]
        assert state["pose"][0, :2].numpy() == pytest.approx(true, abs=1e-4)
        assert math.remainder(state["pose"][0, 2].item() - sim.state.heading, 2 * math.pi) == pytest.approx(
            0.0, abs=1e-4)


class _SteppedTinyNav(TinyNav):
    settings = SimpleNamespace(forward_step=1.0, turn_angle=90.0)  # TinyNav's cell and quarter turn


class _Rounder(torch.nn.Module):
    """Forward, then a right turn, and again: round a one-cell square until the horizon."""

    def encode_instruction(self, texts):
        return torch.zeros(len(texts), 1, 1), torch.ones(len(texts), 1, dtype=torch.bool)

    def initial_state(self, batch_size):
        return torch.zeros(batch_size, 0)

    def step(self, obs, instruction, state, prev_action, not_done):
        turn = (prev_action == FORWARD) & not_done
        n = len(prev_action)
        logits = torch.full((n, 4), -1.0)
        logits[torch.arange(n), torch.where(turn, RIGHT, FORWARD)] = 1.0
        return PolicyOutput(logits, state, torch.zeros(n, 1), torch.zeros(n, 1), {})


def test_evaluation_stops_an_agent_that_circles_and_only_with_the_rule():
    benchmark = _SteppedTinyNav(val=6, max_steps=30)
    policy = _Rounder()
    _, plain = evaluate(policy, benchmark, "val", num_envs=2, async_envs=False)
    assert [r["steps"] for r in plain] == [30] * 6  # round and round to the horizon
    rule = from_config(OmegaConf.create({"stop_when_circling": 4, "circling_radius": 1.5}), benchmark)
    _, stopped = evaluate(policy, benchmark, "val", num_envs=2, async_envs=False, circling=rule)
    # the fifth step forward closes the square (its five positions within 1.41 m): STOP after it
    assert [r["steps"] for r in stopped] == [10] * 6
    assert all(p["path"][:10] == s["path"][:10] for p, s in zip(plain, stopped, strict=True))


def test_the_default_is_on_where_the_benchmark_walks():
    cfg = OmegaConf.create({"stop_when_circling": None, "circling_radius": 1.0})
    rule = from_config(cfg, _SteppedTinyNav())
    assert (rule.moves, rule.radius) == (30, 1.0)
    assert from_config(cfg, TinyNav()) is None  # no step geometry (as the blocks world)
    assert from_config(OmegaConf.create({"stop_when_circling": 0, "circling_radius": 1.5}),
                       _SteppedTinyNav()) is None


def test_the_rule_says_what_it_needs():
    with pytest.raises(UserError, match="stop_when_circling needs a benchmark that walks in steps"):
        from_config(OmegaConf.create({"stop_when_circling": 4, "circling_radius": 1.5}), TinyNav())
    with pytest.raises(UserError, match="needs the action TURN_LEFT"):
        CirclingStop(4, 1.0, action_names=("STOP", "MOVE_FORWARD"), forward_step=0.25, turn_angle=15)
    with pytest.raises(UserError, match=">= 1 steps forward"):
        _rule(moves=0)
    rule = _rule()
    with pytest.raises(UserError, match="needs the environment's 'blocked' observation"):
        rule.update(rule.initial_state(1, "cpu"), torch.tensor([FORWARD]), None, torch.tensor([True]))
