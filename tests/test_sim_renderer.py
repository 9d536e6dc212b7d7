"""Rendering: the box fast path equals embree, depth conventions, sidecar validation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sim_helpers import box_house, simple_room_path

from vln.errors import UserError
from vln.plugins.envs.vlnce.mesh import load_mesh
from vln.plugins.envs.vlnce.renderer import Boxes, CameraSpec, Renderer, sidecar_path
from vln.plugins.envs.vlnce.simulator import SceneSpec, SensorSpec, Simulator, load_scene


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    path = tmp_path_factory.mktemp("house") / "house.glb"
    box_house().save(path)
    return load_scene(SceneSpec(str(path), "y"))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), size=st.sampled_from([(64, 64), (96, 128), (128, 128)]),
       hfov=st.sampled_from([79.0, 90.0]))
def test_box_renderer_matches_embree(house, seed, size, hfov):
    assert house.renderer.kind == "boxes"
    rng = np.random.default_rng(seed)
    pos = house.navgrid.sample_navigable(rng, 1)[0]
    eye = pos + [0, 1.25, 0]
    heading = float(rng.uniform(-math.pi, math.pi))
    cam = CameraSpec(*size, hfov, 0.0, 10.0)
    rgb_e, depth_e = house.renderer.embree.render(eye, heading, 0.0, cam)
    rgb_b, depth_b = house.renderer.box.render(eye, heading, cam)
    differ = np.abs(rgb_e.astype(int) - rgb_b).max(axis=-1) > 2
    assert differ.mean() < 0.005  # only pixels on an edge may fall either way
    assert np.mean(np.abs(depth_e - depth_b) > 1e-3) < 0.005
    assert rgb_b.dtype == np.uint8 and depth_b.dtype == np.float32


def test_box_ids_name_the_box_whose_face_each_pixel_shows(house):
    box = house.renderer.box
    rng = np.random.default_rng(3)
    cam = CameraSpec(48, 64, 90.0, 0.0, 10.0)
    eye = house.navgrid.sample_navigable(rng, 1)[0] + [0, 1.25, 0]
    rgb, _ = box.render(eye, 0.7, cam)
    ids = box.box_ids(eye, 0.7, cam)
    assert ids.shape == (48, 64) and ids.min() >= -1 and ids.max() < len(box.boxes.lo)
    faces = box._shaded[:-1].reshape(-1, 6, 3)  # the six shaded colours of every box
    shown = ids >= 0
    assert shown.mean() > 0.9  # a camera inside a closed house sees walls, floor, ceiling
    matches = (faces[ids[shown]] == rgb[shown][:, None, :]).all(-1).any(-1)
    assert matches.all()
    assert (rgb[~shown] == 0).all()
    assert len(np.unique(ids[shown])) > 3
    # box_ids of the view just rendered reuses its z-buffer; another view gets its own
    other = box.box_ids(eye, 1.9, cam)
    box._last = None
    assert np.array_equal(box.box_ids(eye, 0.7, cam), ids)
    assert np.array_equal(box.box_ids(eye, 1.9, cam), other)
    assert (other != ids).mean() > 0.2


def test_env_over_a_box_scene_passes_the_checker(house, tmp_path):
    from gymnasium.utils.env_checker import check_env

    from vln.plugins.envs.vlnce.config import SimSettings
    from vln.plugins.envs.vlnce.env import VLNCEEnv
    from vln.plugins.envs.vlnce.episodes import VLNEpisode

    ep = VLNEpisode("1", "1", "go through the door", "house.glb", [-2.0, 0.0, -2.0], [0, 0, 0, 1],
                    [2.0, 0.0, -2.0], reference_path=[[-2.0, 0.0, -2.0], [2.0, 0.0, -2.0]],
                    scene_path=house.spec.path)
    env = VLNCEEnv([ep], SimSettings.from_preset("r2r", rgb_size=(48, 64), depth_size=(48, 64), up_axis="y"))
    check_env(env)
    obs, info = env.reset(seed=0)
    assert env.sim.scene.renderer.kind == "boxes" and obs["rgb"].shape == (48, 64, 3)


def test_depth_is_z_depth_normalised(house):
    sim = Simulator(house, SensorSpec((33, 33), (33, 33), 90.0, 0.0, 10.0, 1.25))
    sim.reset(np.array([-2.0, 0.0, 0.0]), math.radians(90))  # facing -x: the wall at x = -4.9
    for renderer in ("boxes", "embree"):
        if renderer == "embree":
            house.renderer.box, saved = None, house.renderer.box
        try:
            rgb, depth = sim.observe()
        finally:
            if renderer == "embree":
                house.renderer.box = saved
        assert depth.shape == (33, 33, 1)
        # centre pixel and a pixel at the same row further right: same z-depth on a flat wall
        assert depth[16, 16, 0] == pytest.approx(0.29, abs=1e-4)
        assert depth[16, 20, 0] == pytest.approx(0.29, abs=1e-4)
        assert (depth >= 0).all() and (depth <= 1).all()


def test_pitch_falls_back_to_embree(house):
    sim = Simulator(house, SensorSpec((33, 33), (33, 33)), tilt_angle=30)
    sim.reset(np.array([-2.0, 0.0, 0.0]), 0.0)
    level, _ = sim.observe()
    sim.step(5)  # LOOK_DOWN
    down, depth_down = sim.observe()
    assert not np.array_equal(level, down)
    # Looking down 30 degrees, the optical axis meets the floor 1.25 / sin(30) = 2.5 m away.
    assert depth_down[16, 16, 0] * 10 == pytest.approx(2.5, abs=1e-3)


def test_simple_room_renders_with_embree():
    scene = load_scene(SceneSpec(str(simple_room_path()), "z"))
    assert scene.renderer.kind == "embree"
    sim = Simulator(scene, SensorSpec((48, 64), (48, 64), 79.0))
    sim.reset(np.array([-3.0, 0.15, 2.0]), math.radians(-45))  # looking at the table and box
    rgb, depth = sim.observe()
    assert rgb.shape == (48, 64, 3) and depth.shape == (48, 64, 1)
    assert (depth > 0).mean() > 0.4 and len(np.unique(rgb.reshape(-1, 3), axis=0)) >= 3


def test_bad_sidecars(tmp_path):
    boxes = box_house()
    glb = tmp_path / "house.glb"
    side = boxes.save(glb)
    mesh = load_mesh(glb)
    data = json.loads(side.read_text())
    data["boxes"] = data["boxes"][2:]  # floor and ceiling missing: stale
    side.write_text(json.dumps(data))
    with pytest.raises(UserError, match="does not match the mesh bounds"):
        Renderer(mesh, Boxes.load(side))
    side.write_text(json.dumps({"format": "something-else", "boxes": []}))
    with pytest.raises(UserError, match=f"bad box sidecar {sidecar_path(glb)}"):
        Boxes.load(side)
    side.write_text("{not json")
    with pytest.raises(UserError, match="bad box sidecar"):
        Boxes.load(side)
