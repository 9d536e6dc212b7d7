"""Scene meshes as one flat triangle soup in habitat's world frame (y up, metres).

The simulator only needs triangles and a colour per triangle: navigability is found by casting
rays down, rendering by casting rays from the camera. Flattening the glTF scene graph here (node
transforms applied) keeps every later stage free of scene-graph logic; simple_room.glb would
otherwise be a heap of unit cubes at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import trimesh

from vln.errors import UserError

# Habitat loads z-up assets (Matterport3D) rotated -90 degrees about x: (x, y, z) -> (x, z, -y).
_Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0, 0.0],
                          [0.0, 0.0, 1.0, 0.0],
                          [0.0, -1.0, 0.0, 0.0],
                          [0.0, 0.0, 0.0, 1.0]])

_DEFAULT_RGB = np.array([180, 180, 180], dtype=np.uint8)


def up_axis_transform(up_axis: str) -> np.ndarray:
    """4x4 transform from a file whose up axis is ``up_axis`` into the habitat frame."""
    if up_axis == "y":
        return np.eye(4)
    if up_axis == "z":
        return _Z_UP_TO_Y_UP.copy()
    raise UserError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


@dataclass
class SceneMesh:
    """Triangles (F, 3) into vertices (V, 3), habitat frame, with one RGB colour per triangle."""

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray  # (F, 3) uint8
    path: Path | None = None
    names: list[str] = field(default_factory=list)  # geometry name of each node, for messages

    @property
    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    @cached_property
    def face_normals(self) -> np.ndarray:
        tri = self.vertices[self.faces]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return n / np.where(length > 0, length, 1.0)

    @classmethod
    def from_trimesh(cls, mesh: trimesh.Trimesh | trimesh.Scene, path: Path | None = None) -> SceneMesh:
        """Accept what the generator builds in memory, so it needs no round trip through a file."""
        scene = mesh if isinstance(mesh, trimesh.Scene) else trimesh.Scene(mesh)
        return _flatten(scene, np.eye(4), path)


def load_mesh(path: str | Path, up_axis: str = "y") -> SceneMesh:
    path = Path(path)
    if not path.is_file():
        raise UserError(f"scene file not found: {path}")
    try:
        scene = trimesh.load(path, force="scene")
    except Exception as exc:  # trimesh raises many types for bad files
        raise UserError(f"cannot read scene mesh {path}: {exc}") from exc
    mesh = _flatten(scene, up_axis_transform(up_axis), path)
    if len(mesh.faces) == 0:
        raise UserError(f"scene mesh {path} has no triangles")
    return mesh


def _flatten(scene: trimesh.Scene, root: np.ndarray, path: Path | None) -> SceneMesh:
    vertices, faces, colors, names = [], [], [], []
    offset = 0
    for node in scene.graph.nodes_geometry:
        transform, geom_name = scene.graph[node]
        geom = scene.geometry.get(geom_name)
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        matrix = root @ transform
        v = trimesh.transform_points(np.asarray(geom.vertices, dtype=np.float64), matrix)
        f = np.asarray(geom.faces, dtype=np.int64)
        if np.linalg.det(matrix[:3, :3]) < 0:  # a mirroring transform flips the winding
            f = f[:, ::-1]
        vertices.append(v)
        faces.append(f + offset)
        colors.append(face_colors(geom))
        names.append(str(geom_name))
        offset += len(v)
    if not faces:
        where = path if path is not None else "in-memory scene"
        raise UserError(f"scene mesh {where} has no triangles")
    return SceneMesh(np.concatenate(vertices), np.concatenate(faces), np.concatenate(colors), path, names)


def face_colors(geom: trimesh.Trimesh) -> np.ndarray:
    """Per-face RGB: explicit colours, else the texture sampled at each face's mean UV, else the
    material's base colour, because renderers of real scans need *some* albedo per triangle."""
    n = len(geom.faces)
    visual = geom.visual
    if visual.kind == "face":
        return np.asarray(visual.face_colors[:, :3], dtype=np.uint8)
    if visual.kind == "vertex":
        vc = np.asarray(visual.vertex_colors[:, :3], dtype=np.float64)
        return vc[geom.faces].mean(axis=1).round().astype(np.uint8)
    if visual.kind == "texture":
        material = visual.material
        image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
        uv = getattr(visual, "uv", None)
        base = _material_color(material)
        if image is not None and uv is not None and len(uv) == len(geom.vertices):
            face_uv = np.asarray(uv, dtype=np.float64)[geom.faces].mean(axis=1)
            sampled = trimesh.visual.color.uv_to_color(face_uv, image)[:, :3].astype(np.float64)
            return (sampled * base / 255.0).round().astype(np.uint8)
        return np.tile(base.round().astype(np.uint8), (n, 1))
    material = getattr(visual, "material", None)
    if material is not None:
        return np.tile(_material_color(material).round().astype(np.uint8), (n, 1))
    return np.tile(_DEFAULT_RGB, (n, 1))


def _material_color(material: object) -> np.ndarray:
    for attr in ("baseColorFactor", "main_color", "diffuse"):
        value = getattr(material, attr, None)
        if value is not None:
            arr = np.asarray(value).ravel()[:3]
            if arr.dtype.kind == "f" and arr.max() <= 1.0:  # linear factors in [0, 1]
                arr = arr * 255.0
            return arr.astype(np.float64)
    return _DEFAULT_RGB.astype(np.float64)
