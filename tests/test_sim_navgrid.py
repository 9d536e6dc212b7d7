"""NavGrid: floor finding, inflation, regions, geodesic distances and paths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from sim_helpers import box_house, simple_room_path

from vln.errors import UserError
from vln.plugins.envs.vlnce.mesh import SceneMesh, load_mesh
from vln.plugins.envs.vlnce.navgrid import NavGrid
from vln.plugins.envs.vlnce.simulator import SceneSpec, load_scene


@pytest.fixture(scope="module")
def room_grid() -> NavGrid:
    return load_scene(SceneSpec(str(simple_room_path()), "z")).navgrid


@pytest.fixture(scope="module")
def house_grid(tmp_path_factory) -> NavGrid:
    path = tmp_path_factory.mktemp("house") / "house.glb"
    box_house().save(path)
    return load_scene(SceneSpec(str(path), "y")).navgrid


def test_simple_room_floor_and_obstacles(room_grid):
    heights = room_grid.positions[:, 1]
    assert np.allclose(heights, 0.1455, atol=1e-3)  # top of the floor slab
    # Open floor, the table (top 1.11 m < agent height) and the 2 m box are not navigable.
    on = room_grid.is_navigable(np.array([[-3.0, 0.15, -3.0], [0.25, 0.15, -0.25], [2.37, 0.15, 1.39],
                                          [7.0, 0.15, 0.0]]))
    assert on.tolist() == [True, False, False, False]
    # Inflation: 0.1 m radius keeps the agent off the big box (x from 1.37) but not 0.2 m away.
    assert not room_grid.is_navigable(np.array([[1.30, 0.15, 1.39]]))[0]
    assert room_grid.is_navigable(np.array([[1.15, 0.15, 1.39]]))[0]
    assert 90 < room_grid.navigable_area < 110


def test_doorway_forces_a_detour(house_grid):
    a, b = np.array([-2.0, 0.0, -2.0]), np.array([2.0, 0.0, -2.0])
    geo = house_grid.geodesic_distance(a, b)
    assert geo > np.linalg.norm(a - b) + 0.5
    path = house_grid.shortest_path(a, b)
    crossing = path[np.argmin(np.abs(path[:, 0]))]
    assert abs(crossing[2]) < 0.5 - house_grid.agent_radius + 0.05  # through the doorway
    # The straight-segment path is nearly as short as the geodesic (grid overestimate <= 2.7 %).
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    assert length <= geo + 1e-6 and length > geo / 1.04
    # The rug (5 cm) is walkable; the sofa is not.
    assert house_grid.is_navigable(np.array([[-3.5, 0.05, 2.5]]))[0]
    assert not house_grid.is_navigable(np.array([[2.7, 0.0, 2.0]]))[0]


def _pairs(grid: NavGrid, seed: int, n: int) -> np.ndarray:
    return grid.sample_navigable(np.random.default_rng(seed), 2 * n).reshape(n, 2, 3)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_geodesic_at_least_euclidean(room_grid, house_grid, seed):
    for grid in (room_grid, house_grid):
        for a, b in _pairs(grid, seed, 3):
            geo = grid.geodesic_distance(a, b)
            assert math.isfinite(geo)
            assert geo >= np.linalg.norm(a - b) - 1e-9
            path = grid.shortest_path(a, b)
            np.testing.assert_allclose(path[0][[0, 2]], a[[0, 2]])
            np.testing.assert_allclose(path[-1][[0, 2]], b[[0, 2]])
            assert all(grid.segment_clear(p, q) for p, q in zip(path[:-1], path[1:], strict=True))
    assert grid.geodesic_distance(a, a) == 0.0


def test_islands_are_dropped_and_no_floor_is_an_error(tmp_path):
    floor = trimesh.creation.box(extents=[6, 0.1, 6])
    floor.apply_translation([0, -0.05, 0])
    platform = trimesh.creation.box(extents=[2, 1.0, 2])  # a 1 m block: its top is unreachable
    platform.apply_translation([1.5, 0.5, 1.5])
    mesh = SceneMesh.from_trimesh(trimesh.util.concatenate([floor, platform]))
    lowest = NavGrid.from_mesh(mesh)
    assert not lowest.is_navigable(np.array([[1.5, 1.0, 1.5]]))[0]
    assert lowest.is_navigable(np.array([[-2.0, 0.0, -2.0]]))[0]
    every = NavGrid.from_mesh(mesh, keep="all")
    assert every.is_navigable(np.array([[1.5, 1.0, 1.5]]))[0]
    assert every.geodesic_distance(np.array([-2.0, 0.0, -2.0]), np.array([1.5, 1.0, 1.5])) == math.inf

    wall = trimesh.creation.box(extents=[0.1, 3, 5])
    path = tmp_path / "wall_only.glb"
    path.write_bytes(trimesh.Scene(wall).export(file_type="glb"))
    with pytest.raises(UserError, match="no navigable floor.*wall_only.glb"):
        NavGrid.from_mesh(load_mesh(path))


def test_two_storeys_joined_by_stairs():
    parts = [trimesh.creation.box(extents=[4, 0.1, 4]), ]
    parts[0].apply_translation([0, -0.05, 0])
    upper = trimesh.creation.box(extents=[4, 0.1, 4])
    upper.apply_translation([0, 1.95, 8.0])  # second storey at 2.0 m, from z = 6 (top of the stairs)
    parts.append(upper)
    for i in range(10):  # 10 steps of 0.2 m rise, 0.4 m run, from z = 2 to z = 6
        step = trimesh.creation.box(extents=[1.2, 0.2 * (i + 1), 0.4])
        step.apply_translation([0, 0.1 * (i + 1), 2.2 + 0.4 * i])
        parts.append(step)
    grid = NavGrid.from_mesh(SceneMesh.from_trimesh(trimesh.util.concatenate(parts)))
    a, b = np.array([0.0, 0.0, 0.0]), np.array([0.0, 2.0, 8.0])
    assert grid.is_navigable(np.stack([a, b])).all()
    geo = grid.geodesic_distance(a, b)
    assert np.linalg.norm(a - b) <= geo < 10.0


def test_a_saved_grid_loads_back_the_same_and_a_broken_one_is_built_again(tmp_path, monkeypatch, caplog):
    """With ``grid_cache`` a scene's grid is read from the folder after its first build, gives the
    same distances and paths, and a truncated file is rebuilt with a warning, not an error."""
    import vln.plugins.envs.vlnce.simulator as simulator

    scene = tmp_path / "house.glb"
    box_house().save(scene)
    spec = SceneSpec(str(scene), "y", grid_cache=str(tmp_path / "grids"))
    built = load_scene(spec).navgrid
    (saved,) = (tmp_path / "grids").glob("house-*.npz")
    simulator.clear_scene_cache()
    monkeypatch.setattr(NavGrid, "from_mesh", classmethod(lambda *a, **k: pytest.fail("built again")))
    read = load_scene(spec).navgrid
    a, b = np.array([-3.0, 0.0, 2.0]), np.array([3.0, 0.0, -2.0])
    assert read.geodesic_distance(a, b) == pytest.approx(built.geodesic_distance(a, b))
    assert np.array_equal(read.shortest_path(a, b), built.shortest_path(a, b))
    assert np.array_equal(read.node_id, built.node_id) and read.spec == built.spec
    monkeypatch.undo()
    saved.write_bytes(saved.read_bytes()[:100])
    simulator.clear_scene_cache()
    with caplog.at_level("WARNING"):
        again = load_scene(spec).navgrid
    assert "does not load" in caplog.text and again.geodesic_distance(a, b) == pytest.approx(
        built.geodesic_distance(a, b))
    simulator.clear_scene_cache()
    other = SceneSpec(str(scene), "y", agent_radius=0.2, grid_cache=str(tmp_path / "grids"))
    load_scene(other)  # other settings, another file
    assert len(list((tmp_path / "grids").glob("house-*.npz"))) == 2
    simulator.clear_scene_cache()
