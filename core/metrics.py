"""Episode metrics shared by every environment: VLN (NE, SR, OS, PL, SPL, nDTW, sDTW) and blocks.

One module computes them for every env so that a number in a table means the same thing whichever
benchmark produced it. Definitions follow VLN-CE / habitat-lab and Ilharco et al. 2019 ("General
Evaluation for Instruction Conditioned Navigation using Dynamic Time Warping"):

- NE   geodesic distance to the goal where the agent ends (metres).
- SR   1 if the agent called STOP with the geodesic distance to the goal < 3.0 m (strict, as VLN-CE).
- OS   1 if the geodesic distance to the goal was < 3.0 m at any point of the path.
- PL   sum of Euclidean distances between consecutive positions (VLN-CE's PathLength).
- SPL  SR * L / max(L, PL), L the geodesic shortest-path length from start to goal.
- nDTW exp(-DTW(Q, R) / (|R| * d_th)), d_th = 3.0 m, DTW the exact dynamic time warping cost with a
       3D Euclidean point cost; R is the dense reference path (VLN-CE's ``_gt`` locations).
- sDTW SR * nDTW.

VLN-CE scores nDTW with ``fastdtw``, an approximation that can overestimate DTW (underestimate
nDTW); ``dtw`` here is exact and still faster (see benchmarks/ndtw.py). The only preprocessing, as
in VLN-CE, is that consecutive repeated agent positions (turns, blocked moves) are merged before the
DTW: otherwise turning in place would add the same matching cost again and lower nDTW. Unlike
VLN-CE, the start position is part of the agent path, as it is in Ilharco et al.'s definition.

numpy only: the env workers, the evaluation and ``vln table`` import this without torch.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

SUCCESS_DISTANCE = 3.0
BLOCK_SIDE = 0.1524

VLN_METRICS = ("ne", "sr", "os", "pl", "spl", "ndtw", "sdtw")
# Rates in [0, 1]: the ones `vln table --scale 100` multiplies (PL and NE stay in metres).
RATE_METRICS = frozenset({"sr", "os", "spl", "ndtw", "sdtw"})
# Lower is better for these; everything else is sorted best-first by descending value.
LOWER_IS_BETTER = frozenset({"ne", "pl", "distance_error", "distance_error_median"})
# Per-episode metrics whose median is reported beside the mean (Misra et al. 2017 report both).
MEDIAN_METRICS = frozenset({"distance_error"})

DISPLAY_NAMES = {
    "ne": "NE",
    "sr": "SR",
    "os": "OS",
    "pl": "PL",
    "spl": "SPL",
    "ndtw": "nDTW",
    "sdtw": "sDTW",
    "distance_error": "mean DE",
    "distance_error_median": "median DE",
}


def _points(path: np.ndarray | Iterable, name: str) -> np.ndarray:
    """Paths arrive as lists from JSON or arrays from the sim; DTW needs a float (N, 3) array."""
    arr = np.asarray(path, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise ValueError(f"{name} must be a non-empty (N, 3) array of positions, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has non-finite coordinates")
    return arr


def merge_repeats(path: np.ndarray | Iterable) -> np.ndarray:
    """Drop positions equal to the one before, so turning in place does not lengthen the path."""
    arr = _points(path, "path")
    keep = np.ones(len(arr), dtype=bool)
    keep[1:] = np.any(arr[1:] != arr[:-1], axis=1)
    return arr[keep]


def path_length(path: np.ndarray | Iterable) -> float:
    arr = _points(path, "path")
    return float(np.sqrt(np.sum(np.diff(arr, axis=0) ** 2, axis=1)).sum())


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean cost matrix, summing dx² + dy² + dz² in that order so each entry is bit-identical to
    the per-pair formula a plain dynamic programme would use; one coordinate at a time keeps the
    temporaries contiguous (3x faster than broadcasting an (N, M, 3) difference)."""
    out = np.subtract.outer(a[:, 0], b[:, 0])
    out *= out
    for k in (1, 2):
        diff = np.subtract.outer(a[:, k], b[:, k])
        diff *= diff
        out += diff
    return np.sqrt(out, out=out)


def dtw(query: np.ndarray | Iterable, reference: np.ndarray | Iterable) -> float:
    """Exact DTW cost with steps (1,0), (0,1), (1,1) and a Euclidean point cost.

    The recurrence D[i,j] = C[i,j] + min(D[i-1,j-1], D[i-1,j], D[i,j-1]) only links a cell to cells
    of the two previous anti-diagonals, so each anti-diagonal is one vectorised update. Every cell
    gets the same floating-point operations as in the row-by-row loop, hence exactly its value,
    in N + M - 1 numpy steps instead of N * M Python steps.
    """
    q = _points(query, "query")
    r = _points(reference, "reference")
    # DTW is symmetric (bit for bit); indexing the buffers by the shorter path keeps them short.
    if len(q) > len(r):
        q, r = r, q
    n, m = len(q), len(r)
    if m == 1:  # then n == 1 too: one cell, and the diagonal stride below would be 0
        return float(pairwise_distances(q, r)[0, 0])
    cost = pairwise_distances(q, r).ravel()
    # Three rotating buffers hold diagonals s-2, s-1 and s of the padded (n+1, m+1) table, indexed
    # by row a; row 0 and column 0 are the inf border. The origin D[0, 0] = 0 only feeds cell (1, 1),
    # so the loop starts from diagonals 1 and 2 and no buffer ever holds a finite border value. A
    # buffer reused for diagonal s last held diagonal s-3: its stale entries lie below the rows that
    # diagonals s+1 and s+2 read, and the border cells they read (index 0, index hi+1) stay inf.
    prev2, prev1, cur = np.full(n + 1, np.inf), np.full(n + 1, np.inf), np.full(n + 1, np.inf)
    prev1[1] = cost[0]
    best = np.empty(n)
    for s in range(3, n + m + 1):
        lo, hi = max(1, s - m), min(n, s - 1)
        k = hi - lo + 1
        # Cost cells (a-1, s-a-1) for a in [lo, hi] lie m-1 apart in the flattened matrix.
        first = (lo - 1) * (m - 1) + s - 2
        diag = cost[first : first + (k - 1) * (m - 1) + 1 : m - 1]
        np.minimum(prev2[lo - 1 : hi], prev1[lo - 1 : hi], out=best[:k])
        np.minimum(best[:k], prev1[lo : hi + 1], out=best[:k])
        np.add(diag, best[:k], out=cur[lo : hi + 1])
        prev2, prev1, cur = prev1, cur, prev2
    return float(prev1[n])


def ndtw(query: np.ndarray | Iterable, reference: np.ndarray | Iterable,
         success_distance: float = SUCCESS_DISTANCE) -> float:
    """Ilharco et al.'s normalisation: |R| * d_th makes nDTW comparable across path lengths."""
    r = _points(reference, "reference")
    return math.exp(-dtw(query, r) / (len(r) * success_distance))


class NDTWTracker:
    """nDTW of a path as it grows, for a reward at every step (Ilharco et al. 2019's nDTW reward,
    r_t = nDTW_t - nDTW_(t-1)). Each new position adds one row of the DTW table, O(|R|), where
    ``ndtw`` of the whole path again would cost O(|Q| |R|) a step; repeats are merged as in
    ``episode_metrics``. Every cell gets the operations of ``dtw``'s, so ``value`` equals
    ``ndtw(merge_repeats(path), reference)`` exactly."""

    def __init__(self, reference: np.ndarray | Iterable, success_distance: float = SUCCESS_DISTANCE) -> None:
        self.reference = _points(reference, "reference")
        self.scale = len(self.reference) * success_distance
        self.row: np.ndarray | None = None
        self.last: np.ndarray | None = None
        self.value = 0.0

    def add(self, position: np.ndarray | Iterable) -> float:
        point = _points([position], "position")
        if self.last is not None and np.array_equal(point, self.last):
            return self.value
        cost = pairwise_distances(point, self.reference)[0]
        if self.row is None:
            row = np.cumsum(cost)
        else:
            best = np.minimum(self.row, np.concatenate(([np.inf], self.row[:-1])))
            row = np.empty_like(cost)
            left = np.inf
            for j, c in enumerate(cost.tolist()):
                left = c + min(float(best[j]), left)
                row[j] = left
        self.row, self.last = row, point
        self.value = math.exp(-float(row[-1]) / self.scale)
        return self.value


def spl(success: float, shortest_path_length: float, agent_path_length: float) -> float:
    """habitat's SPL; a zero-length episode that succeeds standing still scores 1, not 0/0."""
    denominator = max(shortest_path_length, agent_path_length)
    if denominator <= 0.0:
        return float(success)
    return float(success) * shortest_path_length / denominator


def episode_metrics(path: np.ndarray | Iterable, reference_path: np.ndarray | Iterable,
                    geodesic_distances: np.ndarray | Iterable, called_stop: bool,
                    shortest_path_length: float,
                    success_distance: float = SUCCESS_DISTANCE) -> dict[str, float]:
    """All VLN metrics of one episode from what the simulator records along the way.

    ``path`` holds the agent's position after reset and after every action (repeats allowed);
    ``geodesic_distances`` the geodesic distance to the goal at each of those positions.
    """
    points = _points(path, "path")
    geo = np.asarray(geodesic_distances, dtype=np.float64).reshape(-1)
    if len(geo) != len(points):
        raise ValueError(f"geodesic_distances has {len(geo)} entries for a path of {len(points)} positions")
    ne = float(geo[-1])
    sr = float(bool(called_stop) and ne < success_distance)
    pl = path_length(points)
    nd = ndtw(merge_repeats(points), reference_path, success_distance)
    return {
        "ne": ne,
        "sr": sr,
        "os": float(geo.min() < success_distance),
        "pl": pl,
        "spl": spl(sr, float(shortest_path_length), pl),
        "ndtw": nd,
        "sdtw": sr * nd,
    }


def distance_error(final_positions: np.ndarray | Iterable, goal_positions: np.ndarray | Iterable,
                   side_length: float = BLOCK_SIDE) -> float:
    """Misra et al. 2017: sum over blocks of the x–z distance final vs goal, in block lengths.

    Positions are Bisk et al.'s per-block [x, y, z]; y (height) is ignored.
    """
    final = np.asarray(final_positions, dtype=np.float64)
    goal = np.asarray(goal_positions, dtype=np.float64)
    if final.shape != goal.shape or final.ndim != 2 or final.shape[1] != 3:
        raise ValueError(f"block positions must be two (K, 3) arrays of one shape, got {final.shape} "
                         f"and {goal.shape}")
    d = (final - goal)[:, [0, 2]]
    return float(np.sqrt(np.sum(d * d, axis=1)).sum() / side_length)


def summarize(records: Iterable[Mapping[str, float]]) -> dict[str, float]:
    """Aggregate per-episode metrics of one split: the mean of each, plus ``<name>_median`` for the
    metrics papers report by median too, so every env's evaluation produces the same keys."""
    columns: dict[str, list[float]] = {}
    for record in records:
        for key, value in record.items():
            columns.setdefault(key, []).append(float(value))
    if not columns:
        raise ValueError("no episode metrics to summarize")
    out = {key: float(np.mean(values)) for key, values in columns.items()}
    for key in MEDIAN_METRICS & columns.keys():
        out[f"{key}_median"] = float(np.median(columns[key]))
    return out
