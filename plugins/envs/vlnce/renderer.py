"""RGB-D images by ray casting, with an exact fast path for scenes made of axis-aligned boxes.

Camera (habitat's pinhole): looks along -z of its frame, +y up, +x right; ``hfov`` is the
horizontal field of view, square pixels. Depth is z-depth (along the optical axis) in metres,
clipped to [min_depth, max_depth] and normalised to [0, 1] like VLN-CE's depth sensor; rays that
hit nothing read 0 depth and black, as holes do in habitat.

Shading is Lambert-like under one fixed world light plus ambient, using the face normal turned
towards the camera: ``shade = 0.55 + 0.45 * dot(n, L)``. It depends only on the face's colour and
normal, which is what lets the box renderer reproduce the embree image exactly.

Two renderers produce the same images:
  * ``EmbreeRenderer``: any triangle mesh, one embree ray per pixel.
  * ``BoxRenderer``: scenes that are a union of axis-aligned boxes (the procedurally generated
    houses: extruded floor plans, box furniture). With the camera level (pitch 0) each image
    column is a vertical plane, so each box that the column's ray crosses in plan view covers
    at most two contiguous runs of rows in that column (a vertical side face, then its top or
    bottom face), whose rows and depths are closed-form. All (column, box) runs are expanded
    to pixels and resolved with a z-buffer (``np.minimum.at``), all in numpy. Tilted cameras
    (RxR LOOK_UP/LOOK_DOWN) fall back to embree.

Box sidecar format (written by scene generators next to ``<scene>.glb`` as
``<scene>.boxes.json``; a scene that has one is rendered by ``BoxRenderer``)::

    {
      "format": "vln-boxes",
      "version": 1,
      "up_axis": "y",
      "boxes": [
        {"min": [x, y, z], "max": [x, y, z], "color": [r, g, b]},
        ...
      ]
    }

Coordinates are in the frame of the ``.glb`` vertices after its node transforms, whose up axis
is ``up_axis`` ("y" or "z"; when absent, the simulator's ``up_axis`` setting, which it applies to
the mesh too). ``color`` is 0-255 RGB and must equal the colour of the box's faces in the mesh
(face, vertex or material colour). Any other keys (per box or top level: names, rooms, objects)
are ignored here. The boxes must be the
whole visible geometry of the mesh (floors and ceilings included, as thin boxes). A sidecar whose
boxes do not span the mesh's bounding box (1 cm tolerance) is rejected as stale.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from vln.errors import UserError
from vln.io import atomic_write_bytes, atomic_write_text

from .mesh import SceneMesh, up_axis_transform
from .raycast import RayCaster

BOXES_FORMAT = ("vln-boxes", 1)
_FACE_BITS = 20
_FACE_MASK = (1 << _FACE_BITS) - 1
_LIGHT = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])
# Box face normals in a fixed order: +x, -x, +y, -y, +z, -z.
_BOX_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                        dtype=np.float64)


def shade(colors: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Shaded uint8 RGB for colours (..., 3) lit on faces with camera-facing unit normals (..., 3)."""
    factor = 0.55 + 0.45 * (normals @ _LIGHT)
    return np.clip(colors.astype(np.float64) * factor[..., None], 0, 255).round().astype(np.uint8)


def _pack_rgb(rgb: np.ndarray) -> np.ndarray:
    """(M, 3) uint8 -> (M,) uint32 RGBA: one 4-byte gather per pixel instead of a row gather."""
    rgba = np.zeros((len(rgb), 4), np.uint8)
    rgba[:, :3] = rgb
    return rgba.view(np.uint32).ravel()


@dataclass(frozen=True)
class CameraSpec:
    height: int
    width: int
    hfov: float = 90.0  # degrees
    min_depth: float = 0.0
    max_depth: float = 10.0

    @property
    def tan_h(self) -> float:
        return math.tan(math.radians(self.hfov) / 2)

    @property
    def tan_v(self) -> float:
        return self.tan_h * self.height / self.width


def rotation(heading: float, pitch: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation: pitch about the camera x axis, then heading about world +y."""
    ch, sh = math.cos(heading), math.sin(heading)
    cp, sp = math.cos(pitch), math.sin(pitch)
    ry = np.array([[ch, 0.0, sh], [0.0, 1.0, 0.0], [-sh, 0.0, ch]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cp, -sp], [0.0, sp, cp]])
    return ry @ rx


def _camera_dirs(cam: CameraSpec) -> np.ndarray:
    """Per-pixel ray directions in the camera frame with z component -1 (so t is z-depth)."""
    xs = ((2 * np.arange(cam.width) + 1) / cam.width - 1) * cam.tan_h
    ys = (1 - (2 * np.arange(cam.height) + 1) / cam.height) * cam.tan_v
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx, gy, -np.ones_like(gx)], axis=-1).reshape(-1, 3)


def _view(eye: np.ndarray, heading: float, cam: CameraSpec) -> tuple[bytes, float, CameraSpec]:
    """What a z-buffer depends on, exactly: the eye's bits, the heading and the camera."""
    return np.asarray(eye, dtype=np.float64).tobytes(), float(heading), cam


def _normalise_depth(z: np.ndarray, cam: CameraSpec) -> np.ndarray:
    """float32 in [0, 1], a new contiguous array of z's shape; misses (inf) read 0."""
    d = np.empty(z.shape, dtype=np.float32)
    np.clip(z, cam.min_depth, cam.max_depth, out=d, casting="same_kind")
    d -= cam.min_depth
    d *= 1.0 / (cam.max_depth - cam.min_depth)
    d[np.isinf(z)] = 0.0
    return d


class EmbreeRenderer:
    """Any mesh: one embree ray per pixel."""

    def __init__(self, mesh: SceneMesh, caster: RayCaster | None = None) -> None:
        self.mesh = mesh
        self.caster = caster or RayCaster(mesh)
        n = mesh.face_normals
        self._nx, self._ny, self._nz = (np.ascontiguousarray(n[:, i]) for i in range(3))
        # Packed RGBA per (face, side): index 2 * face + (normal facing away), last = background.
        shaded = np.stack([shade(mesh.face_colors, n), shade(mesh.face_colors, -n)], axis=1).reshape(-1, 3)
        self._packed = _pack_rgb(np.vstack([shaded, np.zeros((1, 3), np.uint8)]))
        self._dirs: dict[CameraSpec, np.ndarray] = {}

    def render(self, eye: np.ndarray, heading: float, pitch: float, cam: CameraSpec
               ) -> tuple[np.ndarray, np.ndarray]:
        dirs_c = self._dirs.get(cam)
        if dirs_c is None:
            dirs_c = self._dirs.setdefault(cam, _camera_dirs(cam).astype(np.float32))
        # Written out rather than dirs_c @ R.T: a (P, 3) x (3, 3) product goes to BLAS, whose
        # threads cost more than the whole product on a busy machine.
        rot = rotation(heading, pitch).astype(np.float32)
        dirs = np.empty(dirs_c.shape, dtype=np.float32)
        for i in range(3):
            np.multiply(dirs_c[:, 0], rot[i, 0], out=dirs[:, i])
            dirs[:, i] += dirs_c[:, 1] * rot[i, 1]
            dirs[:, i] += dirs_c[:, 2] * rot[i, 2]
        origins = np.empty_like(dirs)
        origins[:] = np.asarray(eye, dtype=np.float32)
        t, face = self.caster.first_hit(origins, dirs)
        hit = face >= 0
        f = np.where(hit, face, 0)
        facing_away = (self._nx.take(f) * dirs[:, 0] + self._ny.take(f) * dirs[:, 1]
                       + self._nz.take(f) * dirs[:, 2]) > 0
        index = 2 * f + facing_away
        index[~hit] = len(self._packed) - 1
        H, W = cam.height, cam.width
        rgba = self._packed.take(index).view(np.uint8).reshape(H, W, 4)
        return rgba[..., :3], _normalise_depth(t.reshape(H, W, 1), cam)


@dataclass
class Boxes:
    """Axis-aligned boxes in the habitat frame: lo, hi (N, 3) and colours (N, 3) uint8."""

    lo: np.ndarray
    hi: np.ndarray
    colors: np.ndarray

    @classmethod
    def load(cls, path: Path, up_axis: str = "y") -> Boxes:
        try:
            data = json.loads(Path(path).read_text())
            found = (data.get("format"), data.get("version"))
            if found != BOXES_FORMAT:
                raise ValueError(f"format/version is {found}, expected {BOXES_FORMAT}")
            up_axis = data.get("up_axis", up_axis)
            lo = np.array([b["min"] for b in data["boxes"]], dtype=np.float64).reshape(-1, 3)
            hi = np.array([b["max"] for b in data["boxes"]], dtype=np.float64).reshape(-1, 3)
            colors = np.array([b["color"][:3] for b in data["boxes"]], dtype=np.float64).reshape(-1, 3)
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise UserError(f"bad box sidecar {path}: {exc}") from exc
        if len(lo) == 0 or (hi < lo).any() or (colors < 0).any() or (colors > 255).any():
            raise UserError(f"bad box sidecar {path}: needs boxes with min <= max and colours in 0-255")
        m = up_axis_transform(up_axis)[:3, :3]
        a, b = lo @ m.T, hi @ m.T
        return cls(np.minimum(a, b), np.maximum(a, b), colors.round().astype(np.uint8))

    def to_trimesh(self) -> trimesh.Trimesh:
        """The boxes as one triangle mesh with per-face colours (what a sidecar describes)."""
        parts = []
        for lo, hi, color in zip(self.lo, self.hi, self.colors, strict=True):
            box = trimesh.creation.box(extents=np.maximum(hi - lo, 0.0))
            box.apply_translation((lo + hi) / 2)
            box.visual.face_colors = np.append(color, 255)
            parts.append(box)
        return trimesh.util.concatenate(parts)

    def save(self, glb_path: str | Path) -> Path:
        """Write ``glb_path`` (y-up) and its sidecar; returns the sidecar path."""
        glb_path = Path(glb_path)
        glb_path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(glb_path, self.to_trimesh().export(file_type="glb"))
        side = sidecar_path(glb_path)
        atomic_write_text(side, json.dumps(self.to_json()))
        return side

    def to_json(self) -> dict:
        return {"format": BOXES_FORMAT[0], "version": BOXES_FORMAT[1], "up_axis": "y",
                "boxes": [{"min": lo.tolist(), "max": hi.tolist(), "color": c.tolist()}
                          for lo, hi, c in zip(self.lo, self.hi, self.colors, strict=True)]}


def sidecar_path(scene_path: Path) -> Path:
    return scene_path.with_suffix(".boxes.json")


class BoxRenderer:
    """Exact renderer for unions of axis-aligned boxes with a level camera (see module doc)."""

    def __init__(self, boxes: Boxes) -> None:
        self.boxes = boxes
        # Shaded colour of every box face: (N * 6, 3), index box * 6 + face.
        self._shaded = shade(np.repeat(boxes.colors[:, None, :], 6, axis=1),
                             np.broadcast_to(_BOX_NORMALS, (len(boxes.lo), 6, 3))).reshape(-1, 3)
        self._shaded = np.vstack([self._shaded, np.zeros((1, 3), np.uint8)])  # last row: background
        if len(self._shaded) > _FACE_MASK:
            raise UserError(f"box renderer handles at most {_FACE_MASK // 6} boxes, got {len(boxes.lo)}")
        self._packed = _pack_rgb(self._shaded)
        self._background_key = int(np.array(np.inf).view(np.int64)) | (len(self._shaded) - 1)
        self._rows: dict[CameraSpec, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._inv: dict[CameraSpec, np.ndarray] = {}
        # The last view's z-buffer: the room labels ask for the ids of the frame just rendered,
        # and a second z-buffer was half of what a labelled training step cost (benchmarks/README.md).
        self._last: tuple[tuple[bytes, float, CameraSpec], np.ndarray] | None = None
        lo, hi = boxes.lo, boxes.hi
        self._centre_x = (lo[:, 0] + hi[:, 0]) / 2
        self._centre_z = (lo[:, 2] + hi[:, 2]) / 2
        self._radius = np.hypot(hi[:, 0] - lo[:, 0], hi[:, 2] - lo[:, 2]) / 2 + 1e-9

    def _in_frustum(self, eye: np.ndarray, ch: float, sh: float, half_fov: float) -> np.ndarray:
        """Indices of boxes whose plan-view bounding circle is not wholly behind the camera or
        beyond a side plane of the view (a conservative cull: it only saves work)."""
        cx = self._centre_x - eye[0]
        cz = self._centre_z - eye[2]
        depth = -sh * cx - ch * cz
        lateral = np.abs(ch * cx - sh * cz)
        beside = lateral * math.cos(half_fov) - depth * math.sin(half_fov) > self._radius
        # A box around the camera is skipped: the scene's boxes are solids the agent never enters.
        around = (self.boxes.lo <= eye).all(axis=1) & (self.boxes.hi >= eye).all(axis=1)
        out = (depth < -self._radius) | beside | around
        return np.flatnonzero(~out)

    def _row_tables(self, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tables = self._rows.get(cam)
        if tables is None:
            ys = (1 - (2 * np.arange(cam.height) + 1) / cam.height) * cam.tan_v
            # The horizon row of an odd-height image (slope 0) never shows a top or bottom face;
            # a huge finite inverse keeps side faces (depth + 0 * inv) exact there.
            inv = 1.0 / np.where(ys != 0, ys, 1e-300)
            xs = ((2 * np.arange(cam.width) + 1) / cam.width - 1) * cam.tan_h
            tables = self._rows.setdefault(cam, (ys, inv, xs))
        return tables

    def render(self, eye: np.ndarray, heading: float, cam: CameraSpec) -> tuple[np.ndarray, np.ndarray]:
        H, W = cam.height, cam.width
        keys = self._zbuffer(eye, heading, cam)
        self._last = (_view(eye, heading, cam), keys)
        owner = keys & _FACE_MASK
        zbuf = (keys & ~_FACE_MASK).view(np.float64)
        # Gathering through the transposed column-major buffers yields row-major images; colours
        # are gathered as packed 32-bit RGBA (a quarter of the index work), then viewed as RGB.
        rgba = self._packed.take(owner.reshape(W, H).T).view(np.uint8).reshape(H, W, 4)
        return rgba[..., :3], _normalise_depth(zbuf.reshape(W, H).T, cam)[..., None]

    def box_ids(self, eye: np.ndarray, heading: float, cam: CameraSpec) -> np.ndarray:
        """(H, W) index of the box each pixel of ``render`` shows, -1 where it shows none: a
        semantic camera, since a box of a generated house belongs to one room and object."""
        last = self._last
        fresh = last is None or last[0] != _view(eye, heading, cam)
        keys = self._zbuffer(eye, heading, cam) if fresh else last[1]
        owner = (keys & _FACE_MASK).reshape(cam.width, cam.height).T
        return np.where(owner == len(self._shaded) - 1, -1, owner // 6)

    def _zbuffer(self, eye: np.ndarray, heading: float, cam: CameraSpec) -> np.ndarray:
        """(W * H,) column-major keys: the nearest depth per pixel with its face id in the low bits."""
        H, W = cam.height, cam.width
        ys, inv_ys, xs = self._row_tables(cam)
        ex, ey, ez = (float(v) for v in eye)
        ch, sh = math.cos(heading), math.sin(heading)
        dx = xs * ch - sh  # (W,) plan-view ray direction per column, per unit of z-depth
        dz = -xs * sh - ch
        ids = self._in_frustum(np.asarray(eye, dtype=np.float64), ch, sh, math.radians(cam.hfov) / 2)
        lo, hi = self.boxes.lo[ids], self.boxes.hi[ids]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_dx = 1.0 / dx
            inv_dz = 1.0 / dz
            ax = (lo[None, :, 0] - ex) * inv_dx[:, None]  # (W, N)
            bx = (hi[None, :, 0] - ex) * inv_dx[:, None]
            az = (lo[None, :, 2] - ez) * inv_dz[:, None]
            bz = (hi[None, :, 2] - ez) * inv_dz[:, None]
        x_in, x_out = np.minimum(ax, bx), np.maximum(ax, bx)
        z_in, z_out = np.minimum(az, bz), np.maximum(az, bz)
        # A direction parallel to a slab: inside it for all u, or never.
        par_x = ~np.isfinite(inv_dx)
        if par_x.any():
            inside = (lo[:, 0] <= ex) & (ex <= hi[:, 0])
            x_in[par_x] = np.where(inside, -np.inf, np.inf)
            x_out[par_x] = np.where(inside, np.inf, -np.inf)
        par_z = ~np.isfinite(inv_dz)
        if par_z.any():
            inside = (lo[:, 2] <= ez) & (ez <= hi[:, 2])
            z_in[par_z] = np.where(inside, -np.inf, np.inf)
            z_out[par_z] = np.where(inside, np.inf, -np.inf)
        u_in = np.maximum(x_in, z_in)
        u_out = np.minimum(x_out, z_out)
        crossed = (u_in <= u_out) & (u_out > 0)
        # Occlusion culling, exact: in each column the nearest box spanning eye height hides every
        # box entered further away whose height range lies within its own (a wall hides the rooms
        # behind it), since such a box projects inside the wall's run of rows.
        b_lo, b_hi = lo[:, 1] - ey, hi[:, 1] - ey
        straddles = (b_lo <= 0) & (b_hi >= 0)
        occ = np.where(crossed & (u_in > 0) & straddles[None, :], u_in, np.inf)
        j = np.argmin(occ, axis=1)
        u_occ = occ[np.arange(W), j][:, None]
        hidden = (u_in > u_occ) & (b_lo[None, :] >= b_lo[j][:, None]) & (b_hi[None, :] <= b_hi[j][:, None])
        crossed &= ~hidden
        col, box = np.nonzero(crossed)
        u_in, u_out = u_in[col, box], u_out[col, box]
        enters_x = x_in[col, box] >= z_in[col, box]
        ylo = b_lo[box]
        yhi = b_hi[box]
        ahead = u_in > 0
        safe_in = np.where(ahead, u_in, 1.0)
        # Side face: slopes [ylo, yhi] / u_in; face index from the slab entered and the direction.
        side_face = np.where(enters_x, np.where(dx > 0, 1, 0)[col], np.where(dz > 0, 5, 4)[col])
        s_lo = np.where(ahead, ylo / safe_in, np.inf)
        s_hi = np.where(ahead, yhi / safe_in, -np.inf)
        # Top face (box below the eye): slopes [yhi / u_in, yhi / u_out]; bottom: [ylo / u_out, ylo / u_in].
        below = yhi < 0
        above = ylo > 0
        t_lo = np.where(below, np.where(ahead, yhi / safe_in, -np.inf), np.inf)
        t_hi = np.where(below, yhi / u_out, -np.inf)
        b_lo = np.where(above, ylo / u_out, np.inf)
        b_hi = np.where(above, np.where(ahead, ylo / safe_in, np.inf), -np.inf)
        n = len(col)
        s_min = np.concatenate([s_lo, t_lo, b_lo])
        s_max = np.concatenate([s_hi, t_hi, b_hi])
        gid = ids[box] * 6
        face = np.concatenate([gid + side_face, gid + 2, gid + 3])
        plane = np.concatenate([yhi, ylo])  # top/bottom face depth = plane / slope
        # Slope s <-> row i: s = (1 - (2i + 1) / H) tan_v, decreasing in i (infinite slopes clip).
        k = -0.5 * H / cam.tan_v
        r0 = np.clip(np.ceil(k * s_max + (0.5 * H - 0.5)), 0, H).astype(np.int64)
        r1 = np.clip(np.floor(k * s_min + (0.5 * H - 0.5)), -1, H - 1).astype(np.int64)
        length = np.maximum(r1 - r0 + 1, 0)
        ends = np.cumsum(length)
        total = int(ends[-1]) if len(ends) else 0
        # Column-major buffers (pixel = col * H + row): each run is a contiguous range. The z-buffer
        # holds depth and face in one int64: a positive double's bits order like the double, and
        # the low _FACE_BITS mantissa bits (a relative change below 1e-11) carry the face id, so one
        # np.minimum.at resolves visibility and ownership together.
        keys = np.full(H * W, self._background_key, dtype=np.int64)
        if total:
            first = np.tile(col, 3) * H + r0
            pix = np.arange(total) + np.repeat(first - (ends - length), length)
            side_end = int(ends[n - 1]) if n else 0
            depth = np.empty(total)
            depth[:side_end] = np.repeat(u_in, length[:n])
            depth[side_end:] = np.repeat(plane, length[n:]) * self._inv_slope(cam)[pix[side_end:]]
            key = depth.view(np.int64) & ~_FACE_MASK
            key |= np.repeat(face, length)
            np.minimum.at(keys, pix, key)
        return keys

    def _inv_slope(self, cam: CameraSpec) -> np.ndarray:
        """1 / slope of every pixel's row, column-major, for top and bottom face depths."""
        table = self._inv.get(cam)
        if table is None:
            table = self._inv.setdefault(cam, np.tile(self._row_tables(cam)[1], cam.width))
        return table


class Renderer:
    """Picks the box path when the scene has box geometry and the camera is level."""

    def __init__(self, mesh: SceneMesh, boxes: Boxes | None = None, caster: RayCaster | None = None,
                 use_boxes: bool = True) -> None:
        self.embree = EmbreeRenderer(mesh, caster)
        self.box: BoxRenderer | None = None
        if boxes is not None and use_boxes:
            lo, hi = mesh.bounds
            off = max(np.abs(boxes.lo.min(axis=0) - lo).max(), np.abs(boxes.hi.max(axis=0) - hi).max())
            if off > 0.01:
                where = mesh.path if mesh.path is not None else "in-memory scene"
                raise UserError(f"box sidecar of {where} does not match the mesh bounds "
                                f"(boxes {boxes.lo.min(axis=0).round(3).tolist()}..."
                                f"{boxes.hi.max(axis=0).round(3).tolist()}, mesh {lo.round(3).tolist()}..."
                                f"{hi.round(3).tolist()})")
            self.box = BoxRenderer(boxes)

    @property
    def kind(self) -> str:
        return "boxes" if self.box is not None else "embree"

    def render(self, eye: np.ndarray, heading: float, pitch: float, cam: CameraSpec
               ) -> tuple[np.ndarray, np.ndarray]:
        if self.box is not None and abs(pitch) < 1e-9:
            return self.box.render(eye, heading, cam)
        return self.embree.render(eye, heading, pitch, cam)
