"""Navigability grid: where an agent of a given radius and height can stand, and how far apart
two places are when walking.

Why a layered grid rather than a navmesh: it is built from the mesh by one batch of vertical
rays, it is exact enough at 5 cm for 0.25 m steps, every query is an array lookup, and several
floors (stairs in Matterport3D houses) live in separate layers of the same cell.

Construction (``NavGrid.from_mesh``):
  1. Rays are cast straight down through the centre of every ``cell_size`` cell; each upward
     facing surface (slope <= ``max_slope`` degrees) with at least ``agent_height`` of free
     space above it is a floor candidate ("layer") of that cell. Steep triangles (walls, sides
     of furniture), which vertical rays never hit, are sampled every half cell; a layer with such
     a sample between ``max_climb`` and ``agent_height`` above it is dropped. This also settles
     coincident faces (a wall standing on a floor slab), where a ray reports only one of the two.
  2. A layer is free when every cell touched by the agent's disc (``agent_radius``) has a layer
     within ``max_climb`` of its height: walls, furniture and ledges are thereby inflated by the
     agent's radius, as recast does for habitat's navmesh.
  3. Free layers of neighbouring cells within ``max_climb`` of each other are joined: 8 grid
     neighbours, plus the 8 knight moves when ``connectivity=16`` (both intermediate cells must
     be free), which brings the grid's overestimate of Euclidean distance from 8.2 % down to
     2.7 % at no cost per query.
  4. One connected region is kept (``keep``): by default the lowest region at least a quarter
     the size of the largest, so roofs, table tops and wall tops (islands the agent could never
     walk to) are not navigable.

Geodesic distances are Dijkstra distances over that graph, computed once per goal cell and
cached, plus the straight distances from each point to its cell centre; this never falls below
the Euclidean distance. Paths follow the Dijkstra tree and are then shortened by line-of-sight
checks into straight segments, like habitat's ``get_straight_shortest_path_points``.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from vln.errors import UserError
from vln.io import atomic_write_bytes

from .mesh import SceneMesh
from .raycast import RayCaster

_ORTHO = [(1, 0), (0, 1), (-1, 0), (0, -1)]
_DIAG = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
# Heights come from float32 ray hits: a 0.2 m step must pass a 0.2 m max_climb.
_HEIGHT_EPS = 1e-3


@dataclass(frozen=True)
class NavGridSpec:
    cell_size: float = 0.05
    agent_radius: float = 0.1
    agent_height: float = 1.5
    max_climb: float = 0.2
    max_slope: float = 45.0
    connectivity: int = 16
    keep: str = "lowest"  # lowest | largest | all


class NavGrid:
    """Grid cells (ix along x, iz along z) from ``origin`` (x0, z0); each cell has up to K floor
    layers. ``node_of`` maps continuous points to graph nodes; everything else builds on it."""

    def __init__(self, origin: tuple[float, float], layer_h: np.ndarray, free: np.ndarray,
                 spec: NavGridSpec, source: str = "mesh") -> None:
        self._describe(origin, layer_h, spec, source)
        node_id = np.full(layer_h.shape, -1, dtype=np.int64)
        node_id[free] = np.arange(int(free.sum()))
        graph, positions = _build_graph(layer_h, node_id, self.origin, spec)
        keep = _select_region(graph, positions, spec.keep, spec.cell_size)
        if not keep.any():
            raise UserError(f"no navigable floor found in {source} (agent radius {spec.agent_radius} m, "
                            f"height {spec.agent_height} m)")
        if not keep.all():
            remap = np.full(len(keep), -1, dtype=np.int64)
            remap[keep] = np.arange(int(keep.sum()))
            valid = node_id >= 0
            node_id[valid] = remap[node_id[valid]]
            graph = graph[keep][:, keep].tocsr()
            positions = positions[keep]
        self._index(node_id, graph, positions)

    def _describe(self, origin: tuple[float, float], layer_h: np.ndarray, spec: NavGridSpec,
                  source: str) -> None:
        self.origin = (float(origin[0]), float(origin[1]))
        self.spec = spec
        self.cell_size = spec.cell_size
        self.agent_radius = spec.agent_radius
        self.agent_height = spec.agent_height
        self.max_climb = spec.max_climb
        self.source = source
        self.shape = layer_h.shape[:2]  # (nz, nx)
        self.layer_h = layer_h

    def _index(self, node_id: np.ndarray, graph: csr_matrix, positions: np.ndarray) -> None:
        """The lookups every query uses, from the kept nodes."""
        self.node_id = node_id
        self._flat_id = node_id.reshape(-1, node_id.shape[-1])
        # Heights of removed layers become inf so a lookup can never match them.
        self._flat_h = np.where(node_id >= 0, self.layer_h, np.inf).reshape(self._flat_id.shape)
        self.graph: csr_matrix = graph
        self.positions = positions  # (N, 3) node centres on the floor
        self._tree = cKDTree(positions)
        self._fields: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._goals: dict[tuple[float, ...], tuple[np.ndarray, int]] = {}
        # Never a lateral margin wider than half the narrowest passage the grid allows.
        self._path_margin = 0.5 * self.cell_size

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mesh(cls, mesh: SceneMesh | trimesh.Trimesh | trimesh.Scene, *, cell_size: float = 0.05,
                  agent_radius: float = 0.1, agent_height: float = 1.5, max_climb: float = 0.2,
                  max_slope: float = 45.0, connectivity: int = 16, keep: str = "lowest") -> NavGrid:
        if connectivity not in (8, 16):
            raise UserError(f"NavGrid connectivity must be 8 or 16, got {connectivity}")
        if keep not in ("lowest", "largest", "all"):
            raise UserError(f"NavGrid keep must be lowest, largest or all, got {keep!r}")
        if not isinstance(mesh, SceneMesh):
            mesh = SceneMesh.from_trimesh(mesh)
        spec = NavGridSpec(cell_size, agent_radius, agent_height, max_climb, max_slope, connectivity, keep)
        source = str(mesh.path) if mesh.path is not None else "in-memory scene"
        lo, hi = mesh.bounds
        nx = max(1, int(math.ceil((hi[0] - lo[0]) / cell_size)))
        nz = max(1, int(math.ceil((hi[2] - lo[2]) / cell_size)))
        xs = lo[0] + (np.arange(nx) + 0.5) * cell_size
        zs = lo[2] + (np.arange(nz) + 0.5) * cell_size
        gx, gz = np.meshgrid(xs, zs)  # (nz, nx)
        top = hi[1] + 1.0
        origins = np.stack([gx.ravel(), np.full(gx.size, top), gz.ravel()], axis=1)
        dirs = np.tile([0.0, -1.0, 0.0], (gx.size, 1))
        ts, faces = RayCaster(mesh).all_hits(origins, dirs, max_hits=32)
        heights = top - ts  # descending along axis 1, -inf past the last hit
        ny = np.where(faces >= 0, mesh.face_normals[np.maximum(faces, 0), 1], 0.0)
        # Clearance: distance up to the nearest distinct surface above each hit.
        above = np.full_like(heights, np.inf)
        for k in range(1, heights.shape[1]):
            prev = above[:, k - 1].copy()
            distinct = heights[:, k - 1] > heights[:, k] + 1e-3
            above[:, k] = np.where(distinct, heights[:, k - 1], prev)
        clearance = above - heights
        flat_enough = ny >= math.cos(math.radians(max_slope))
        walkable = (faces >= 0) & flat_enough & (clearance >= agent_height - _HEIGHT_EPS)
        counts = walkable.sum(axis=1)
        k_max = max(1, min(8, int(counts.max(initial=0))))
        cand = np.where(walkable, heights, np.nan)
        cand = np.sort(cand, axis=1)[:, :k_max]  # ascending, NaN last
        layer_h = cand.reshape(nz, nx, k_max)
        _remove_obstructed(layer_h, mesh, (float(lo[0]), float(lo[2])), spec)
        free = _inflate(layer_h, spec)
        return cls((float(lo[0]), float(lo[2])), layer_h, free, spec, source)

    # ------------------------------------------------------------------ on disk
    def save(self, path: Path) -> Path:
        """The grid as plain arrays (npz, read back without unpickling), written atomically, so a
        process that loads the scene again skips the rays and the graph (0.9 s a generated house)."""
        buffer = io.BytesIO()
        np.savez_compressed(buffer, origin=np.array(self.origin), layer_h=self.layer_h, node_id=self.node_id,
                            indptr=self.graph.indptr, indices=self.graph.indices, data=self.graph.data,
                            positions=self.positions, spec=np.array(json.dumps(asdict(self.spec))))
        return atomic_write_bytes(path, buffer.getvalue())

    @classmethod
    def load(cls, path: Path, source: str) -> NavGrid:
        """A grid ``save`` wrote; ``source`` names the scene it was built from, for error messages."""
        with np.load(path, allow_pickle=False) as z:
            n = len(z["positions"])
            grid = cls.__new__(cls)
            spec = NavGridSpec(**json.loads(str(z["spec"])))
            grid._describe(tuple(z["origin"]), z["layer_h"], spec, source)
            grid._index(z["node_id"], csr_matrix((z["data"], z["indices"], z["indptr"]), shape=(n, n)),
                        z["positions"])
        return grid

    # ------------------------------------------------------------------ point queries
    def node_of(self, points: np.ndarray, tolerance: float | None = None) -> np.ndarray:
        """Graph node under each point (N, 3), -1 where the point is not on the navigable area.

        A point is on a layer when its height is within ``tolerance`` (default: max_climb + 0.3 m)
        of it; habitat navmesh heights sit a few centimetres off the rendered floor.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        tol = self.max_climb + 0.3 if tolerance is None else tolerance
        if len(pts) == 1:  # the per-step queries: plain Python beats a dozen tiny numpy calls
            return np.array([self._node_of_point(*pts[0].tolist(), tol)], dtype=np.int64)
        nz, nx = self.shape
        fx = (pts[:, 0] - self.origin[0]) * (1.0 / self.cell_size)
        fz = (pts[:, 2] - self.origin[1]) * (1.0 / self.cell_size)
        inside = (fx >= 0) & (fx < nx) & (fz >= 0) & (fz < nz)
        cell = np.where(inside, fz.astype(np.int64) * nx + fx.astype(np.int64), 0)
        ids = self._flat_id[cell]  # (N, K)
        diff = np.abs(self._flat_h[cell] - pts[:, 1:2])
        if ids.shape[1] == 1:
            best_id, best_diff = ids[:, 0], diff[:, 0]
        else:
            diff = np.where(ids >= 0, diff, np.inf)
            best = np.argmin(diff, axis=1)
            rows = np.arange(len(ids))
            best_id, best_diff = ids[rows, best], diff[rows, best]
        return np.where(inside & (best_diff <= tol), best_id, -1)

    def _node_of_point(self, x: float, y: float, z: float, tol: float) -> int:
        nz, nx = self.shape
        fx = (x - self.origin[0]) / self.cell_size
        fz = (z - self.origin[1]) / self.cell_size
        if not (0 <= fx < nx and 0 <= fz < nz):
            return -1
        cell = int(fz) * nx + int(fx)
        best, best_diff = -1, tol
        for node, h in zip(self._flat_id[cell].tolist(), self._flat_h[cell].tolist(), strict=True):
            if node >= 0 and abs(h - y) <= best_diff:
                best, best_diff = node, abs(h - y)
        return best

    def is_navigable(self, points: np.ndarray) -> np.ndarray:
        return self.node_of(points) >= 0

    def snap(self, point: np.ndarray) -> np.ndarray:
        """The nearest navigable point: the point itself on the floor if it is navigable, else
        the nearest free cell centre."""
        p = np.asarray(point, dtype=np.float64).reshape(3)
        node = self.node_of(p)[0]
        if node >= 0:
            return np.array([p[0], self.positions[node, 1], p[2]])
        _, nearest = self._tree.query(p)
        return self.positions[int(nearest)].copy()

    def sample_navigable(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform over the navigable area: a random free cell, then a uniform point inside it."""
        nodes = rng.integers(0, len(self.positions), size=n)
        jitter = (rng.random((n, 2)) - 0.5) * self.cell_size * 0.999
        pts = self.positions[nodes].copy()
        pts[:, 0] += jitter[:, 0]
        pts[:, 2] += jitter[:, 1]
        return pts

    @property
    def navigable_area(self) -> float:
        return len(self.positions) * self.cell_size ** 2

    # ------------------------------------------------------------------ distances
    def _field(self, goal_node: int) -> tuple[np.ndarray, np.ndarray]:
        """Distances to the goal node and the next hop towards it, for every node; cached because
        the expert and the metrics ask for the same goal every step."""
        cached = self._fields.get(goal_node)
        if cached is None:
            dist, pred = dijkstra(self.graph, directed=False, indices=goal_node, return_predecessors=True)
            cached = (dist, pred)
            self._fields[goal_node] = cached
        return cached

    def _resolve(self, point: np.ndarray) -> tuple[np.ndarray, int]:
        """A point on the grid and its node: off-grid points (goals just beside a wall) are snapped
        first, as habitat snaps to its navmesh."""
        p = np.asarray(point, dtype=np.float64).reshape(3)
        node = int(self.node_of(p)[0])
        if node < 0:
            p = self.snap(p)
            node = int(self.node_of(p)[0])
        return p, node

    def geodesic_distance(self, a: np.ndarray, b: np.ndarray) -> float:
        return float(self.geodesic_distances(np.asarray(a, dtype=np.float64).reshape(1, 3), b)[0])

    def geodesic_distances(self, points: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """Geodesic distance from each of ``points`` (N, 3) to ``goal``; inf if unreachable."""
        g, g_node = self._resolve_goal(goal)
        dist, _ = self._field(g_node)
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        if len(pts) == 1:
            return np.array([self._geodesic_point(pts[0], g, g_node, dist)])
        nodes = self.node_of(pts)
        out = np.empty(len(pts))
        for i in np.flatnonzero(nodes < 0):  # rare: snap each stray point individually
            pts[i], nodes[i] = self._resolve(pts[i])
        centre_off = np.linalg.norm(pts - self.positions[nodes], axis=1)
        goal_off = float(np.linalg.norm(g - self.positions[g_node]))
        out[:] = dist[nodes] + centre_off + goal_off
        same = nodes == g_node
        out[same] = np.linalg.norm(pts[same] - g, axis=1)
        return out

    def _geodesic_point(self, p: np.ndarray, g: np.ndarray, g_node: int, dist: np.ndarray) -> float:
        node = self._node_of_point(*p.tolist(), self.max_climb + 0.3)
        if node < 0:
            p, node = self._resolve(p)
        if node == g_node:
            return math.dist(p.tolist(), g.tolist())
        return (float(dist[node]) + math.dist(p.tolist(), self.positions[node].tolist())
                + math.dist(g.tolist(), self.positions[g_node].tolist()))

    def _resolve_goal(self, goal: np.ndarray) -> tuple[np.ndarray, int]:
        """``_resolve`` memoised: the metrics and the expert ask about one goal every step."""
        key = tuple(np.asarray(goal, dtype=np.float64).reshape(3).tolist())
        hit = self._goals.get(key)
        if hit is None:
            hit = self._goals[key] = self._resolve(np.array(key))
        return hit

    def _node_path(self, a_node: int, goal_node: int) -> list[int]:
        dist, pred = self._field(goal_node)
        if not np.isfinite(dist[a_node]):
            return []
        path = [a_node]
        node = a_node
        while node != goal_node:
            node = int(pred[node])
            path.append(node)
        return path

    def route(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Centres of the grid cells the shortest path from a to b crosses, in order (cell_size
        apart): dense where ``shortest_path`` keeps only corners; empty (0, 3) if b is unreachable."""
        _, a_node = self._resolve(a)
        _, b_node = self._resolve_goal(b)
        return self.positions[self._node_path(a_node, b_node)].reshape(-1, 3)

    def shortest_path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Straight-segment path from a to b (first row a on the floor, last row b); empty (0, 3)
        if b cannot be reached from a."""
        a, a_node = self._resolve(a)
        b, b_node = self._resolve(b)
        nodes = self._node_path(a_node, b_node)
        if not nodes:
            return np.zeros((0, 3))
        a = np.array([a[0], self.positions[a_node, 1], a[2]])
        b = np.array([b[0], self.positions[b_node, 1], b[2]])
        chain = np.vstack([a, self.positions[nodes[1:-1]], b]) if len(nodes) > 1 else np.vstack([a, b])
        out = [chain[0]]
        i = 0
        while i < len(chain) - 1:
            j = self._furthest_visible(chain, i)
            out.append(chain[j])
            i = j
        return np.array(out)

    def next_waypoint(self, a: np.ndarray, b: np.ndarray, lookahead: float = 5.0) -> np.ndarray | None:
        """The first corner of the straight path from a to b (what the expert steers at), found
        without building the whole path; None if b is unreachable."""
        a, a_node = self._resolve(a)
        b, b_node = self._resolve(b)
        nodes = self._node_path(a_node, b_node)
        if not nodes:
            return None
        cap = max(2, int(lookahead / self.cell_size))
        if len(nodes) <= cap:
            chain = np.vstack([a, self.positions[nodes[1:-1]], b]) if len(nodes) > 1 else np.vstack([a, b])
        else:
            chain = np.vstack([a, self.positions[nodes[1:cap]]])
        return chain[self._furthest_visible(chain, 0)]

    def _furthest_visible(self, chain: np.ndarray, i: int) -> int:
        """Largest j > i with a clear straight segment chain[i] -> chain[j] (binary search: the
        Dijkstra chain bends around obstacles monotonically enough for it), at least i + 1."""
        lo, hi = i + 1, len(chain) - 1
        if self.segment_clear(chain[i], chain[hi], self._path_margin):
            return hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self.segment_clear(chain[i], chain[mid], self._path_margin):
                lo = mid
            else:
                hi = mid
        return lo

    # ------------------------------------------------------------------ segments
    def _samples(self, a: np.ndarray, b: np.ndarray, ref_end: float | None) -> tuple[np.ndarray, np.ndarray]:
        length = float(np.hypot(b[0] - a[0], b[2] - a[2]))
        n = max(2, int(math.ceil(length / (0.5 * self.cell_size))) + 1)
        t = np.arange(n) * (1.0 / (n - 1))
        pts = a[None, :] + t[:, None] * (b - a)[None, :]
        end_y = a[1] if ref_end is None else ref_end
        pts[:, 1] = a[1] + t * (end_y - a[1])
        return t, pts

    def _walk(self, pts: np.ndarray) -> tuple[np.ndarray, int]:
        """Nodes under consecutive points and how many leading points are reachable one from the
        next (on a free node, no height jump above max_climb)."""
        nodes = self.node_of(pts)
        ok = nodes >= 0
        h = self.positions[np.maximum(nodes, 0), 1]
        ok[1:] &= np.abs(h[1:] - h[:-1]) <= self.max_climb + _HEIGHT_EPS
        bad = np.flatnonzero(~ok)
        return nodes, (len(pts) if len(bad) == 0 else int(bad[0]))

    def segment_clear(self, a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> bool:
        """Whether an agent can walk straight from a to b (and, with a margin, also along the two
        parallel lines ``margin`` to each side, which keeps paths off obstacle corners)."""
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        offsets = [np.zeros(3)]
        d = b - a
        horiz = math.hypot(d[0], d[2])
        if margin > 0 and horiz > 1e-9:
            side = np.array([-d[2], 0.0, d[0]]) / horiz * margin
            offsets += [side, -side]
        for off in offsets:
            _, pts = self._samples(a + off, b + off, b[1])
            _, good = self._walk(pts)
            if good < len(pts):
                return False
        return True

    def trace(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The furthest point on the floor reachable walking straight from a towards b."""
        a = np.asarray(a, dtype=np.float64)
        b = np.asarray(b, dtype=np.float64)
        _, pts = self._samples(a, b, None)
        nodes, good = self._walk(pts)
        if good == 0:
            return a.copy()
        last = pts[good - 1].copy()
        last[1] = self.positions[nodes[good - 1], 1]
        return last


def _steep_samples(mesh: SceneMesh, spec: NavGridSpec) -> np.ndarray:
    """Points (P, 3) every half cell over every steep triangle (walls, furniture sides): vertical
    rays never see a vertical wall, and an open wall plane (scanned meshes) has no top face."""
    steep = np.abs(mesh.face_normals[:, 1]) < math.cos(math.radians(spec.max_slope))
    tri = mesh.vertices[mesh.faces[steep]]  # (T, 3, 3)
    if len(tri) == 0:
        return np.zeros((0, 3))
    # Span each triangle from the corner opposite its longest edge, so a long thin sliver (the side
    # of a floor slab) gets points along its length only.
    opposite = np.linalg.norm(np.roll(tri, -1, axis=1) - np.roll(tri, 1, axis=1), axis=2)  # edge facing k
    apex = np.argmax(opposite, axis=1)
    rows = np.arange(len(tri))
    a = tri[rows, apex]
    ab = tri[rows, (apex + 1) % 3] - a
    ac = tri[rows, (apex + 2) % 3] - a
    step = 0.5 * spec.cell_size
    n1 = np.clip(np.ceil(np.linalg.norm(ab, axis=1) / step), 1, 4000).astype(np.int64)
    n2 = np.clip(np.ceil(np.linalg.norm(ac, axis=1) / step), 1, 4000).astype(np.int64)
    key = n1 * 4001 + n2
    out = []
    for k in np.unique(key):
        m1, m2 = divmod(int(k), 4001)
        s, t = np.meshgrid(np.arange(m1 + 1) / m1, np.arange(m2 + 1) / m2, indexing="ij")
        keep = s + t <= 1 + 1e-9
        s, t = s[keep], t[keep]
        sel = key == k
        pts = a[sel, None, :] + s[None, :, None] * ab[sel, None, :] + t[None, :, None] * ac[sel, None, :]
        out.append(pts.reshape(-1, 3))
    return np.concatenate(out)


def _remove_obstructed(layer_h: np.ndarray, mesh: SceneMesh, origin: tuple[float, float],
                       spec: NavGridSpec) -> None:
    """Drop layers with a steep surface between max_climb and agent_height above them (in place)."""
    nz, nx, k = layer_h.shape
    pts = _steep_samples(mesh, spec)
    ix = np.floor((pts[:, 0] - origin[0]) / spec.cell_size).astype(np.int64)
    iz = np.floor((pts[:, 2] - origin[1]) / spec.cell_size).astype(np.int64)
    ok = (ix >= 0) & (ix < nx) & (iz >= 0) & (iz < nz)
    cell, y = iz[ok] * nx + ix[ok], pts[ok, 1]
    flat = layer_h.reshape(nz * nx, k)
    with np.errstate(invalid="ignore"):
        rel = y[:, None] - flat[cell]  # (P, K)
        hit = (rel > spec.max_climb + _HEIGHT_EPS) & (rel < spec.agent_height - _HEIGHT_EPS)
    rows, layers = np.nonzero(hit)
    flat[cell[rows], layers] = np.nan


def _inflate(layer_h: np.ndarray, spec: NavGridSpec) -> np.ndarray:
    """A layer is free if every cell the agent's disc touches supports a floor within max_climb."""
    nz, nx, k = layer_h.shape
    c = spec.cell_size
    r = int(math.ceil(spec.agent_radius / c + 0.5))
    padded = np.full((nz + 2 * r, nx + 2 * r, k), np.nan)
    padded[r:r + nz, r:r + nx] = layer_h
    free = ~np.isnan(layer_h)
    for di in range(-r, r + 1):
        for dj in range(-r, r + 1):
            gap = c * math.hypot(max(abs(di) - 0.5, 0.0), max(abs(dj) - 0.5, 0.0))
            if gap >= spec.agent_radius or (di == 0 and dj == 0):
                continue
            shifted = padded[r + di:r + di + nz, r + dj:r + dj + nx]  # (nz, nx, K)
            with np.errstate(invalid="ignore"):
                near = np.abs(layer_h[..., :, None] - shifted[..., None, :]) <= spec.max_climb + _HEIGHT_EPS
            free &= near.any(axis=-1)
    return free


def _neighbours(layer_h: np.ndarray, node_id: np.ndarray, di: int, dj: int) -> np.ndarray:
    """For every node, the node in the cell (iz + di, ix + dj) whose height is closest within
    max_climb, or -1. Returned per node (flat, length N)."""
    nz, nx, k = layer_h.shape
    tgt_h = np.full_like(layer_h, np.nan)
    tgt_id = np.full_like(node_id, -1)
    zs = slice(max(di, 0), nz + min(di, 0))
    zd = slice(max(-di, 0), nz + min(-di, 0))
    xs = slice(max(dj, 0), nx + min(dj, 0))
    xd = slice(max(-dj, 0), nx + min(-dj, 0))
    tgt_h[zd, xd] = layer_h[zs, xs]
    tgt_id[zd, xd] = node_id[zs, xs]
    with np.errstate(invalid="ignore"):
        diff = np.abs(layer_h[..., :, None] - tgt_h[..., None, :])
    diff = np.where(tgt_id[..., None, :] >= 0, diff, np.inf)
    diff = np.nan_to_num(diff, nan=np.inf)
    best = np.argmin(diff, axis=-1)
    best_diff = np.take_along_axis(diff, best[..., None], axis=-1)[..., 0]
    best_id = np.take_along_axis(tgt_id, best, axis=-1)
    valid = node_id >= 0
    return best_id[valid], best_diff[valid]


def _build_graph(layer_h: np.ndarray, node_id: np.ndarray, origin: tuple[float, float],
                 spec: NavGridSpec) -> tuple[csr_matrix, np.ndarray]:
    n = int((node_id >= 0).sum())
    iz, ix, kk = np.nonzero(node_id >= 0)
    order = node_id[iz, ix, kk]
    positions = np.empty((n, 3))
    positions[order, 0] = origin[0] + (ix + 0.5) * spec.cell_size
    positions[order, 1] = layer_h[iz, ix, kk]
    positions[order, 2] = origin[1] + (iz + 0.5) * spec.cell_size
    climb = spec.max_climb + _HEIGHT_EPS

    def nb(di: int, dj: int) -> np.ndarray:
        ids, diffs = _neighbours(layer_h, node_id, di, dj)
        out = np.full(n, -1, dtype=np.int64)
        ok = (ids >= 0) & (diffs <= climb)
        out[order[ok]] = ids[ok]
        return out

    step = {d: nb(*d) for d in _ORTHO + _DIAG}

    def follow(first: np.ndarray, d: tuple[int, int]) -> np.ndarray:
        out = np.full(n, -1, dtype=np.int64)
        ok = first >= 0
        out[ok] = step[d][first[ok]]
        return out

    src, dst = [], []
    for d in [(1, 0), (0, 1)]:
        ok = step[d] >= 0
        src.append(np.flatnonzero(ok))
        dst.append(step[d][ok])
    for di, dj in [(1, 1), (1, -1)]:
        via_a = follow(step[(di, 0)], (0, dj))
        via_b = follow(step[(0, dj)], (di, 0))
        ok = (step[(di, dj)] >= 0) & (via_a == step[(di, dj)]) & (via_b == step[(di, dj)])
        src.append(np.flatnonzero(ok))
        dst.append(step[(di, dj)][ok])
    if spec.connectivity == 16:
        # knight move (2a, b) passes through the cells (a, 0) and (a, b) of the first column.
        for (a1, b1), (a2, b2) in [((1, 0), (1, 1)), ((1, 0), (1, -1)), ((0, 1), (1, 1)), ((0, -1), (1, -1))]:
            via_a = follow(step[(a1, b1)], (a2, b2))
            via_b = follow(step[(a2, b2)], (a1, b1))
            ok = (via_a >= 0) & (via_a == via_b)
            src.append(np.flatnonzero(ok))
            dst.append(via_a[ok])
    src_a = np.concatenate(src)
    dst_a = np.concatenate(dst)
    weights = np.linalg.norm(positions[src_a] - positions[dst_a], axis=1)
    graph = coo_matrix((weights, (src_a, dst_a)), shape=(n, n)).tocsr()
    return graph, positions


def _select_region(graph: csr_matrix, positions: np.ndarray, keep: str, cell: float) -> np.ndarray:
    n = graph.shape[0]
    if n == 0 or keep == "all":
        return np.ones(n, dtype=bool)
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    if keep == "largest":
        return labels == int(np.argmax(sizes))
    big = np.flatnonzero(sizes >= 0.25 * sizes.max())
    medians = [float(np.median(positions[labels == lab, 1])) for lab in big]
    return labels == int(big[int(np.argmin(medians))])
