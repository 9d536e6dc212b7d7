"""Agent motion, collisions with and without sliding, and the geodesic expert."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from sim_helpers import box_house, simple_room_path

from vln.plugins.envs.vlnce.simulator import (
    MOVE_FORWARD,
    STOP,
    TURN_LEFT,
    TURN_RIGHT,
    SceneSpec,
    ShortestPathFollower,
    Simulator,
    expert_trajectory,
    heading_from_quaternion,
    load_scene,
    quaternion_from_heading,
)


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    path = tmp_path_factory.mktemp("house") / "house.glb"
    box_house().save(path)
    return load_scene(SceneSpec(str(path), "y"))


@pytest.fixture(scope="module")
def room():
    return load_scene(SceneSpec(str(simple_room_path()), "z"))


def test_pose_conventions(house):
    for h in (-2.0, 0.0, 0.5, 3.0):
        assert heading_from_quaternion(quaternion_from_heading(h)) == pytest.approx(h)
    sim = Simulator(house, turn_angle=15)
    sim.reset(np.array([-2.0, 0.0, 0.0]), 0.0)
    sim.step(MOVE_FORWARD)  # heading 0 walks towards -z
    np.testing.assert_allclose(sim.state.position, [-2.0, 0.0, -0.25], atol=1e-5)
    sim.step(TURN_LEFT)
    assert sim.state.heading == pytest.approx(math.radians(15))
    sim.step(TURN_RIGHT)
    sim.step(TURN_RIGHT)
    assert sim.state.heading == pytest.approx(math.radians(-15))
    # TURN_LEFT six times from heading 0 faces -x: forward then decreases x.
    sim.reset(np.array([-2.0, 0.0, 0.0]), math.radians(90))
    sim.step(MOVE_FORWARD)
    np.testing.assert_allclose(sim.state.position, [-2.25, 0.0, 0.0], atol=1e-5)


def test_sliding_along_a_wall(house):
    start = np.array([-4.5, 0.0, 0.0])
    heading = math.radians(60)  # towards the x = -4.9 wall, 30 degrees off its normal
    sliding = Simulator(house, allow_sliding=True)
    sliding.reset(start, heading)
    blocked = Simulator(house, allow_sliding=False)
    blocked.reset(start, heading)
    for _ in range(6):
        sliding.step(MOVE_FORWARD)
        blocked.step(MOVE_FORWARD)
    grid = house.navgrid
    assert grid.is_navigable(np.stack([sliding.state.position, blocked.state.position])).all()
    # Both stop at the wall (inflated by the radius); only the sliding agent keeps moving along it.
    wall_x = -4.9 + grid.agent_radius
    assert sliding.state.position[0] < wall_x + grid.cell_size * 2
    assert blocked.state.position[0] < wall_x + grid.cell_size * 2
    assert sliding.state.position[2] < blocked.state.position[2] - 0.5
    before = blocked.state.position.copy()
    assert blocked.step(MOVE_FORWARD)  # collided
    np.testing.assert_allclose(blocked.state.position, before)


@settings(max_examples=15, deadline=None)
@given(actions=st.lists(st.sampled_from([MOVE_FORWARD, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT]), min_size=5,
                        max_size=60),
       seed=st.integers(0, 1000), sliding=st.booleans())
def test_agent_never_ends_a_step_in_an_obstacle(house, room, actions, seed, sliding):
    for scene in (house, room):
        sim = Simulator(scene, allow_sliding=sliding)
        rng = np.random.default_rng(seed)
        sim.reset(scene.navgrid.sample_navigable(rng, 1)[0], float(rng.uniform(-3, 3)))
        for a in actions:
            sim.step(a)
            assert scene.navgrid.is_navigable(sim.state.position[None])[0]


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), sliding=st.booleans())
@example(seed=4649, sliding=False)  # no sliding, both headings at a jamb blocked: it turned to and fro
def test_expert_reaches_the_goal(house, seed, sliding):
    grid = house.navgrid
    rng = np.random.default_rng(seed)
    start, goal = grid.sample_navigable(rng, 2)
    sim = Simulator(house, allow_sliding=sliding)
    sim.reset(start, float(rng.uniform(-math.pi, math.pi)))
    actions, locations = expert_trajectory(sim, goal, goal_radius=0.5)
    assert actions[-1] == STOP
    assert grid.geodesic_distance(sim.state.position, goal) <= 0.5
    # Close to optimal: walked at most the geodesic plus a few steps of slack.
    walked = np.linalg.norm(np.diff(np.asarray(locations), axis=0), axis=1).sum()
    assert walked <= grid.geodesic_distance(start, goal) * 1.1 + 0.75
    assert len(locations) == 1 + actions.count(MOVE_FORWARD)


def test_expert_walks_straight_on_a_bearing_between_two_headings(house):
    """An open line whose bearing is half a turn off every heading: the expert keeps going forward
    (habitat's one-turn bound) instead of turning at every step; with half a turn it zigzags."""
    start, goal = np.array([-4.4, 0.0, 0.5]), np.array([-0.6, 0.0, -1.2])  # 4.2 m across one room
    bearing = math.atan2(-(goal[0] - start[0]), -(goal[2] - start[2]))
    turns = {}
    for tolerance in (1.0, 0.5):
        sim = Simulator(house)
        sim.reset(start, bearing + math.radians(7.5) + 1e-4)
        follower = ShortestPathFollower(sim, forward_tolerance=tolerance)
        actions = []
        while (a := follower.next_action(goal)) != STOP and len(actions) < 200:
            sim.step(a)
            actions.append(a)
        assert house.navgrid.geodesic_distance(sim.state.position, goal) <= 0.5
        turns[tolerance] = sum(a in (TURN_LEFT, TURN_RIGHT) for a in actions)
    assert turns[1.0] <= 2 and turns[0.5] >= 10
