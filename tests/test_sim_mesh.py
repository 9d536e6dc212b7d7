"""Mesh loading: scene-graph transforms, up axis, per-face colours, bad files."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from PIL import Image
from sim_helpers import simple_room_path

from vln.errors import UserError
from vln.plugins.envs.vlnce.mesh import load_mesh


def test_simple_room_node_transforms_and_up_axis():
    path = simple_room_path()
    z_up = load_mesh(path, up_axis="z")
    assert len(z_up.faces) == 84
    lo, hi = z_up.bounds
    # The raw geometry is unit cubes; only the scene graph makes a 10 m room 2.2 m tall.
    assert hi[0] - lo[0] == pytest.approx(10.53, abs=0.05)
    assert hi[2] - lo[2] == pytest.approx(10.85, abs=0.05)
    assert hi[1] - lo[1] == pytest.approx(2.21, abs=0.05)
    y_up = load_mesh(path, up_axis="y")
    assert y_up.bounds[1, 1] - y_up.bounds[0, 1] == pytest.approx(10.85, abs=0.05)  # file y is up here
    # (x, y, z) -> (x, z, -y)
    np.testing.assert_allclose(z_up.vertices[:, 0], y_up.vertices[:, 0])
    np.testing.assert_allclose(z_up.vertices[:, 1], y_up.vertices[:, 2])
    np.testing.assert_allclose(z_up.vertices[:, 2], -y_up.vertices[:, 1])
    assert (z_up.face_colors == 204).all(axis=1).sum() >= 72  # PBR base colour 0.8 of the cubes


def test_texture_is_sampled_per_face(tmp_path):
    image = np.zeros((2, 2, 3), np.uint8)
    image[:, 0] = [255, 0, 0]  # left half red (u < 0.5)
    image[:, 1] = [0, 0, 255]  # right half blue
    verts = np.array([[0, 0, 0], [1, 0, 0], [1, 0, 1], [0, 0, 1], [2, 0, 0], [3, 0, 0], [3, 0, 1], [2, 0, 1]],
                     dtype=float)
    faces = np.array([[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]])
    uv = np.array([[0.1, 0.5]] * 4 + [[0.9, 0.5]] * 4)
    material = trimesh.visual.material.PBRMaterial(baseColorTexture=Image.fromarray(image),
                                                   baseColorFactor=[255, 255, 255, 255])
    mesh = trimesh.Trimesh(verts, faces, process=False,
                           visual=trimesh.visual.TextureVisuals(uv=uv, material=material))
    path = tmp_path / "quad.glb"
    path.write_bytes(trimesh.Scene(mesh).export(file_type="glb"))
    loaded = load_mesh(path)
    red = loaded.face_colors[loaded.vertices[loaded.faces].mean(axis=1)[:, 0] < 1.5]
    blue = loaded.face_colors[loaded.vertices[loaded.faces].mean(axis=1)[:, 0] > 1.5]
    assert (red[:, 0] > 200).all() and (red[:, 2] < 50).all()
    assert (blue[:, 2] > 200).all() and (blue[:, 0] < 50).all()


@pytest.mark.parametrize("suffix", ["obj", "ply", "glb"])
def test_other_formats_and_face_colours(tmp_path, suffix):
    box = trimesh.creation.box(extents=[1, 2, 3])
    box.visual.face_colors = [10, 200, 30, 255]
    path = tmp_path / f"box.{suffix}"
    box.export(path)
    mesh = load_mesh(path)
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -1, -1.5], [0.5, 1, 1.5]], atol=1e-6)
    np.testing.assert_allclose(mesh.face_colors.mean(axis=0), [10, 200, 30], atol=2)


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(UserError, match="nowhere.glb"):
        load_mesh(tmp_path / "nowhere.glb")
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF not really")
    with pytest.raises(UserError, match="broken.glb"):
        load_mesh(bad)
    with pytest.raises(UserError, match="up_axis"):
        load_mesh(simple_room_path(), up_axis="x")
