"""Blocks dynamics and the A* demonstrations: failed moves, detours, never through a block."""

from __future__ import annotations

import numpy as np
import pytest
from blocks_helpers import DATA, SIDE, needs_data

from vln.plugins.envs.blocks import world as W
from vln.plugins.envs.blocks.data import load_split

RULES = W.Rules(SIDE)
N, S, E, WEST = range(4)


def test_a_move_steps_one_tenth_along_its_axis():
    positions = np.array([[0.0, 0.0], [0.8, 0.8]])
    for direction, delta in zip((N, S, E, WEST), ([0.1, 0], [-0.1, 0], [0, -0.1], [0, 0.1]), strict=True):
        moved = W.try_move(positions, 0, direction, RULES)
        np.testing.assert_allclose(moved[0], delta)
        np.testing.assert_array_equal(moved[1], positions[1])
    np.testing.assert_array_equal(positions[0], [0.0, 0.0])  # the input is never modified


@pytest.mark.parametrize("positions, block, direction, why", [
    ([[1.2, 0.0]], 0, N, "the centre would leave the 2.5 m ground plane"),
    ([[0.0, -1.2]], 0, E, "the centre would leave the 2.5 m ground plane"),
    ([[0.0, 0.0], [0.25, 0.0]], 0, N, "the squares would overlap"),
    ([[0.0, 0.0], [0.25, 0.1]], 0, N, "the squares would overlap at a corner"),
    ([[0.0, 0.0], [0.2535, 0.0]], 0, N, "the squares would touch (within the 2 mm tolerance)"),
    ([[0.0, 0.0]], 3, N, "there is no block 3"),
])
def test_failed_moves(positions, block, direction, why):
    assert W.try_move(np.array(positions, dtype=float), block, direction, RULES) is None, why


def test_moves_that_clear_a_neighbour_succeed():
    # 0.1 + 0.1524 + 2 mm apart is free; blocks the corpus placed touching can still move apart
    assert W.try_move(np.array([[0.0, 0.0], [0.26, 0.0]]), 0, N, RULES) is not None
    touching = np.array([[0.0, 0.0], [0.15, 0.0]])
    assert W.try_move(touching, 0, S, RULES) is not None
    assert W.try_move(touching, 0, E, RULES) is None  # sliding along it keeps touching


def test_distance_error_sums_blocks_in_block_lengths():
    goal = np.array([[0.0, 0.0], [0.5, 0.5]])
    now = np.array([[SIDE * 3, 0.0], [0.5, 0.5 + SIDE * 4]])
    assert W.distance_error(now, goal, SIDE) == pytest.approx(7.0)


def _replay(start: np.ndarray, moves: list[int]) -> list[np.ndarray]:
    states = [start]
    for a in moves:
        states.append(W.try_move(states[-1], a // 4, a % 4, RULES))
        assert states[-1] is not None, "a demonstration move failed"
    return states


def test_a_straight_demonstration_is_shortest():
    start = np.array([[0.0, 0.0], [0.9, 0.9]])
    moves = W.plan_block(start, 0, np.array([0.3, -0.2]), RULES, max_moves=39)
    assert sorted(moves) == sorted([W.action_of(0, N)] * 3 + [W.action_of(0, E)] * 2)


def test_an_open_demonstration_is_one_l_whose_first_leg_is_the_longer_way():
    # "two left and five up": the block goes up first (the main direction), turns once
    start = np.array([[0.0, 0.0], [-0.9, -0.9]])
    for target, first, second in (([0.5, -0.2], N, E), ([-0.2, 0.5], WEST, S), ([-0.3, -0.3], S, E)):
        moves = W.plan_block(start, 0, np.array(target), RULES, max_moves=39)
        legs = [m % 4 for m in moves]
        n_first = max(abs(round(t / RULES.step)) for t in target)
        assert legs == [first] * n_first + [second] * (len(moves) - n_first), target


def test_the_demonstration_detours_around_a_wall_and_never_enters_a_block():
    # a wall of blocks between the start and the goal, open only at its far end
    wall = [[0.3, z] for z in np.arange(-0.9, 0.61, 0.16)]
    start = np.array([[0.0, 0.0], *wall])
    goal_point = np.array([0.6, 0.0])
    moves = W.plan_block(start, 0, goal_point, RULES, max_moves=60)
    states = _replay(start, moves)
    assert np.linalg.norm(states[-1][0] - goal_point) < 1e-9
    assert len(moves) > 6  # the direct line is 6 moves; the wall forces a detour
    for state in states[1:]:
        assert not W.blocked(state[0], state[1:], RULES)


def _reachable(start: np.ndarray, block: int, limit: int) -> list[np.ndarray]:
    """Every position of ``block`` reachable by legal moves (an independent breadth-first search)."""
    seen = {tuple(np.round(start[block], 6))}
    frontier, found = [start], [start[block]]
    for _ in range(limit):
        nxt = []
        for state in frontier:
            for d in range(4):
                moved = W.try_move(state, block, d, RULES)
                key = None if moved is None else tuple(np.round(moved[block], 6))
                if key is not None and key not in seen:
                    seen.add(key)
                    nxt.append(moved)
                    found.append(moved[block])
        frontier = nxt
    return found


def test_an_unreachable_goal_ends_at_the_closest_reachable_point():
    # the goal is enclosed by eight blocks: the block stops at the closest point outside them
    goal = np.array([0.3, 0.3])
    ring = [goal + [dx, dz] for dx in (-0.2, 0.0, 0.2) for dz in (-0.2, 0.0, 0.2) if dx or dz]
    start = np.array([[-0.6, 0.3], *ring])
    moves = W.plan_block(start, 0, goal, RULES, max_moves=39)
    final = _replay(start, moves)[-1][0]
    best = min(np.linalg.norm(p - goal) for p in _reachable(start, 0, 39))
    assert np.linalg.norm(final - goal) == pytest.approx(best)
    assert best > 0.25  # outside the ring


def test_a_short_budget_limits_the_demonstration():
    start = np.array([[0.0, 0.0]])
    assert len(W.plan_block(start, 0, np.array([0.0, 0.9]), RULES, max_moves=4)) == 4


def test_the_expert_puts_a_displaced_block_back_first():
    goal = np.array([[0.0, 0.0], [0.6, 0.6]])
    now = np.array([[0.0, 0.0], [0.6, 0.7]])  # the agent pushed block 1 west
    plan = W.expert_plan(now, goal, 0, RULES, max_moves=39)
    assert plan == [W.action_of(1, E)]
    assert W.expert_plan(goal, goal, 0, RULES, max_moves=39) == []


@needs_data
def test_corpus_demonstrations_never_pass_through_a_block():
    episodes = load_split(DATA, "dev")[::40]
    for ep in episodes:
        rules = W.Rules(ep.side_length)
        moves, points = W.demonstration(ep.start, ep.goal, ep.block, rules, max_moves=39)
        others = np.delete(ep.start, ep.block, axis=0)
        assert len(moves) <= 39
        assert not W.blocked(points[1:], others, rules).any(), ep.episode_id
        np.testing.assert_allclose(_replay(ep.start, moves)[-1][ep.block], points[-1])
