"""Thin wrapper over embreex: the one place rays meet triangles (nav grid and renderer).

embreex is called directly rather than through ``trimesh.ray``: trimesh's wrapper recomputes
hit locations and bookkeeping per call, which costs more than the ray casting itself at the
image sizes the renderer uses.
"""

from __future__ import annotations

import numpy as np
from embreex import mesh_construction, rtcore_scene

from .mesh import SceneMesh


class RayCaster:
    def __init__(self, mesh: SceneMesh) -> None:
        self.mesh = mesh
        self._scene = rtcore_scene.EmbreeScene()
        mesh_construction.TriangleMesh(scene=self._scene,
                                       vertices=mesh.vertices.astype(np.float32),
                                       indices=mesh.faces.astype(np.int32))

    def first_hit(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray parameter t (in units of |direction|; inf on a miss) and face index (-1 on a miss)."""
        res = self._scene.run(np.ascontiguousarray(origins, dtype=np.float32),
                              np.ascontiguousarray(directions, dtype=np.float32), output=1)
        face = res["primID"].astype(np.int64)
        t = np.where(face >= 0, res["tfar"].astype(np.float64), np.inf)
        return t, face

    def all_hits(self, origins: np.ndarray, directions: np.ndarray, max_hits: int = 16,
                 eps: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
        """Every surface along each ray, nearest first: t (R, K) inf-padded and faces (R, K).

        Embree reports one hit per ray, so rays that hit are re-cast from just past the hit.
        """
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions, dtype=np.float64)
        n = len(origins)
        ts = np.full((n, max_hits), np.inf)
        faces = np.full((n, max_hits), -1, dtype=np.int64)
        active = np.arange(n)
        travelled = np.zeros(n)
        for k in range(max_hits):
            if len(active) == 0:
                break
            start = origins[active] + directions[active] * travelled[active, None]
            t, face = self.first_hit(start, directions[active])
            hit = face >= 0
            active, t, face = active[hit], t[hit], face[hit]
            travelled[active] += t
            ts[active, k] = travelled[active]
            faces[active, k] = face
            travelled[active] += eps
        return ts, faces
