"""Top-down map of a scene's navigability grid with paths drawn on it, for videos and reports.

Drawn from the grid rather than rendered from the mesh: it shows what the agent can actually
walk on (including the inflation by its radius), which is what explains a path that detours.
Image rows run along +z, columns along +x (north up is -z, as habitat's maps).
"""

from __future__ import annotations

import numpy as np

from .navgrid import NavGrid

NAVIGABLE = (235, 235, 235)
FLOOR = (170, 170, 170)  # a floor, but too close to an obstacle or unreachable
BLOCKED = (60, 60, 60)
REFERENCE = (40, 170, 60)
AGENT = (30, 90, 220)
START = (250, 170, 0)
GOAL = (220, 40, 40)


def topdown_map(grid: NavGrid, *, reference_path: np.ndarray | None = None,
                agent_path: np.ndarray | None = None, goal: np.ndarray | None = None,
                height: float | None = None, pixels_per_cell: int = 2) -> np.ndarray:
    """uint8 RGB (nz * s, nx * s, 3). ``height`` picks the storey (default: that of the first
    path point, else the lowest navigable level)."""
    if height is None:
        for p in (agent_path, reference_path):
            if p is not None and len(p):
                height = float(np.asarray(p)[0][1])
                break
        else:
            height = float(grid.positions[:, 1].min())
    nz, nx, _ = grid.layer_h.shape
    near = np.abs(grid.layer_h - height) <= grid.max_climb + 0.3
    floor = (near & ~np.isnan(grid.layer_h)).any(axis=-1)
    navigable = (near & (grid.node_id >= 0)).any(axis=-1)
    img = np.empty((nz, nx, 3), dtype=np.uint8)
    img[:] = BLOCKED
    img[floor] = FLOOR
    img[navigable] = NAVIGABLE
    s = max(1, int(pixels_per_cell))
    img = np.repeat(np.repeat(img, s, axis=0), s, axis=1)

    def to_px(points: np.ndarray) -> np.ndarray:
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        col = (pts[:, 0] - grid.origin[0]) / grid.cell_size * s
        row = (pts[:, 2] - grid.origin[1]) / grid.cell_size * s
        return np.stack([row, col], axis=1)

    def draw_polyline(points: np.ndarray | None, color: tuple[int, int, int], width: int) -> None:
        if points is None or len(points) == 0:
            return
        px = to_px(points)
        if len(px) == 1:
            px = np.vstack([px, px])
        segs = []
        for a, b in zip(px[:-1], px[1:], strict=True):
            n = int(np.ceil(np.abs(b - a).max())) + 1
            segs.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
        dots = np.concatenate(segs)
        stamp(dots, color, width)

    def stamp(px: np.ndarray, color: tuple[int, int, int], radius: int) -> None:
        r = np.arange(-radius, radius + 1)
        off = np.stack(np.meshgrid(r, r, indexing="ij"), axis=-1).reshape(-1, 2)
        off = off[(off ** 2).sum(axis=1) <= radius * radius]
        pts = (np.floor(px)[:, None, :] + off[None]).reshape(-1, 2).astype(np.int64)
        ok = (pts[:, 0] >= 0) & (pts[:, 0] < img.shape[0]) & (pts[:, 1] >= 0) & (pts[:, 1] < img.shape[1])
        img[pts[ok, 0], pts[ok, 1]] = color

    width = max(1, s // 2)
    draw_polyline(reference_path, REFERENCE, width)
    draw_polyline(agent_path, AGENT, width)
    start = agent_path if agent_path is not None and len(agent_path) else reference_path
    if start is not None and len(start):
        stamp(to_px(np.asarray(start)[:1]), START, 2 * width + 1)
    if goal is not None:
        stamp(to_px(goal), GOAL, 2 * width + 1)
    return img
