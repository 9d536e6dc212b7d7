"""A numpy rasteriser for the table seen from above: north (+x) up, east (-z) to the right.

Each block is a square sprite, drawn once per decoration and pasted at its pixel position, so a
frame costs a copy of the background plus one small paste per block. Digit blocks carry their
number (1-20) in a built-in 3x5 bitmap font; logo blocks carry one of 20 procedurally generated
textures (a distinct colour with a distinct pattern), standing in for the brand logos of the
original Unity scene. The goal is never drawn.
"""

from __future__ import annotations

import colorsys

import numpy as np

_FONT = {  # 3 x 5 digits
    "0": ("###", "#.#", "#.#", "#.#", "###"),
    "1": (".#.", "##.", ".#.", ".#.", "###"),
    "2": ("###", "..#", "###", "#..", "###"),
    "3": ("###", "..#", ".##", "..#", "###"),
    "4": ("#.#", "#.#", "###", "..#", "..#"),
    "5": ("###", "#..", "###", "..#", "###"),
    "6": ("###", "#..", "###", "#.#", "###"),
    "7": ("###", "..#", ".#.", ".#.", ".#."),
    "8": ("###", "#.#", "###", "#.#", "###"),
    "9": ("###", "#.#", "###", "..#", "###"),
}
TABLE_COLOUR = np.array([176, 142, 100], dtype=np.uint8)  # wood
DIGIT_BLOCK_COLOUR = np.array([236, 236, 228], dtype=np.uint8)
INK = np.array([20, 20, 20], dtype=np.uint8)


def _glyphs(text: str) -> np.ndarray:
    """The text as a (5, 4 * len - 1) bool bitmap, one blank column between digits."""
    cols = []
    for i, ch in enumerate(text):
        if i:
            cols.append(np.zeros((5, 1), dtype=bool))
        cols.append(np.array([[c == "#" for c in row] for row in _FONT[ch]], dtype=bool))
    return np.concatenate(cols, axis=1)


def _stamp(canvas: np.ndarray, mask: np.ndarray, colour: np.ndarray) -> None:
    """Centre ``mask`` on ``canvas``, cropping it if the sprite is smaller."""
    h, w = canvas.shape[:2]
    mh, mw = mask.shape
    top, left = (h - mh) // 2, (w - mw) // 2
    src = mask[max(0, -top): mh - max(0, top + mh - h), max(0, -left): mw - max(0, left + mw - w)]
    canvas[max(0, top): max(0, top) + src.shape[0], max(0, left): max(0, left) + src.shape[1]][src] = colour


def _pattern(index: int, size: int) -> np.ndarray:
    """Pattern ``index`` (0-19) as a (size, size) bool mask: each a different simple figure."""
    r, c = np.mgrid[0:size, 0:size]
    m = size - 1
    mid = m / 2
    d = np.hypot(r - mid, c - mid)
    figures = [
        d <= size * 0.22,  # dot
        np.abs(d - size * 0.3) <= 0.7,  # ring
        (np.abs(r - mid) <= 0.6) | (np.abs(c - mid) <= 0.6),  # plus
        (np.abs(r - c) <= 0.6) | (np.abs(r + c - m) <= 0.6),  # cross
        r % 2 == 0,  # horizontal stripes
        c % 2 == 0,  # vertical stripes
        (r + c) % 2 == 0,  # checker
        (r + c) % 3 == 0,  # diagonal stripes
        r <= mid,  # top half
        c <= mid,  # left half
        r >= c,  # lower triangle
        (r <= 1) | (r >= m - 1) | (c <= 1) | (c >= m - 1),  # frame
        (np.abs(r - mid) + np.abs(c - mid)) <= size * 0.35,  # diamond
        (r <= mid) & (c <= mid) | (r > mid) & (c > mid),  # quadrants
        (c <= 1) | (r >= m - 1),  # L
        (r <= 1) | (np.abs(c - mid) <= 0.6),  # T
        (r - mid) ** 2 + (c - mid) ** 2 >= (size * 0.45) ** 2,  # corners
        np.abs(r - mid) <= 0.6,  # bar
        (r % 3 == 0) & (c % 3 == 0),  # dots grid
        (np.abs(r - c) <= 0.6),  # diagonal line
    ]
    return figures[index % len(figures)]


class Renderer:
    """Renders (N, 2) x-z positions to an (S, S, 3) uint8 image of the table."""

    def __init__(self, image_size: int, table_half: float, side: float, max_blocks: int = 20) -> None:
        self.size = image_size
        self.table_half = table_half
        self.scale = image_size / (2 * table_half)  # pixels per metre
        self.block_px = max(3, int(round(side * self.scale)))
        self.background = np.broadcast_to(TABLE_COLOUR, (image_size, image_size, 3)).copy()
        self.sprites = {"digit": [self._digit_sprite(i + 1) for i in range(max_blocks)],
                        "logo": [self._logo_sprite(i) for i in range(max_blocks)]}

    def _digit_sprite(self, number: int) -> np.ndarray:
        sprite = np.broadcast_to(DIGIT_BLOCK_COLOUR, (self.block_px, self.block_px, 3)).copy()
        _stamp(sprite, _glyphs(str(number)), INK)
        return sprite

    def _logo_sprite(self, index: int) -> np.ndarray:
        # hues spaced by the golden ratio so neighbouring indices differ strongly
        hue = (index * 0.618034) % 1.0
        base = np.array(colorsys.hsv_to_rgb(hue, 0.75, 0.9)) * 255
        ink = np.array([255, 255, 255]) if index % 2 else np.array([25, 25, 25])
        sprite = np.broadcast_to(base.astype(np.uint8), (self.block_px, self.block_px, 3)).copy()
        sprite[_pattern(index, self.block_px)] = ink.astype(np.uint8)
        return sprite

    def pixel(self, positions: np.ndarray) -> np.ndarray:
        """(N, 2) x-z -> (N, 2) integer (row, col) of each block's top-left corner."""
        rows = (self.table_half - positions[:, 0]) * self.scale
        cols = (self.table_half - positions[:, 1]) * self.scale
        corner = np.stack([rows, cols], axis=1) - self.block_px / 2
        return np.round(corner).astype(np.int64)

    def render(self, positions: np.ndarray, decoration: str) -> np.ndarray:
        image = self.background.copy()
        sprites = self.sprites[decoration]
        b = self.block_px
        for index, (r, c) in enumerate(self.pixel(positions)):
            r0, c0 = max(r, 0), max(c, 0)
            r1, c1 = min(r + b, self.size), min(c + b, self.size)
            if r0 < r1 and c0 < c1:
                image[r0:r1, c0:c1] = sprites[index][r0 - r: r1 - r, c0 - c: c1 - c]
        return image
