"""Exact vectorised nDTW (vln.metrics) vs a straightforward Python DP vs fastdtw (what VLN-CE uses).

Run: python benchmarks/ndtw.py [--sizes 100 250 500 1000] [--seed 0] [--episode 500 32]

Then the per-step nDTW reward (``env.reward=ndtw``) over one episode of ``--episode`` steps against
a reference of that many points: ``NDTWTracker`` (one DTW row a step) against ``ndtw`` of the whole
path so far at every step, which must give the same value at every step.

Both paths of each pair are random walks with 0.25 m steps (VLN-CE's forward step), so the cost
matrix looks like a real episode's. Each timing is the best of a few repeats. Exits 1 if the
vectorised value differs from the plain DP's by even one bit, or if it is not faster than both.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np
from fastdtw import fastdtw

from vln.metrics import SUCCESS_DISTANCE, NDTWTracker, dtw, ndtw

T = TypeVar("T")


def plain_dtw(query: list[list[float]], reference: list[list[float]]) -> float:
    """The row-by-row dynamic programme everyone writes first."""
    n, m = len(query), len(reference)
    table = [[math.inf] * (m + 1) for _ in range(n + 1)]
    table[0][0] = 0.0
    for i in range(1, n + 1):
        qx, qy, qz = query[i - 1]
        row, above = table[i], table[i - 1]
        for j in range(1, m + 1):
            rx, ry, rz = reference[j - 1]
            dx, dy, dz = qx - rx, qy - ry, qz - rz
            row[j] = math.sqrt(dx * dx + dy * dy + dz * dz) + min(above[j - 1], above[j], row[j - 1])
    return table[n][m]


def vlnce_fastdtw(query: list[list[float]], reference: list[list[float]]) -> float:
    """fastdtw called the way VLN-CE's NDTW measure calls it: lists and a numpy-norm callback."""
    return fastdtw(query, reference, dist=lambda a, b: np.linalg.norm(np.array(b) - np.array(a), ord=2))[0]


def best_time(fn: Callable[[], T], repeats: int) -> tuple[float, T]:
    """The best wall time of ``repeats`` >= 1 calls, and the last call's value."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        value = fn()
        times.append(time.perf_counter() - start)
    return min(times), value


def reward_episode(steps: int, points: int, rng: np.random.Generator) -> bool:
    """Times one episode's per-step nDTW both ways; True if they agree at every step."""
    path = np.cumsum(rng.normal(scale=0.25 / math.sqrt(3), size=(steps, 3)), axis=0)
    reference = np.cumsum(rng.normal(scale=0.25 / math.sqrt(3), size=(points, 3)), axis=0)

    def tracked() -> list[float]:
        tracker = NDTWTracker(reference)
        return [tracker.add(p) for p in path]

    def recomputed() -> list[float]:
        return [ndtw(path[: i + 1], reference) for i in range(steps)]

    t_track, a = best_time(tracked, 3)
    t_full, b = best_time(recomputed, 1)
    print(f"per-step nDTW over a {steps}-step episode, {points}-point reference: "
          f"tracker {t_track * 1e3:.1f} ms, recomputed {t_full * 1e3:.1f} ms ({t_full / t_track:.1f}x), "
          f"same at every step: {a == b}")
    return a == b


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 250, 500, 1000])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episode", type=int, nargs=2, default=[500, 32], metavar=("STEPS", "POINTS"))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)

    header = (f"{'points':>6} | {'exact ms':>9} | {'plain DP ms':>11} | {'fastdtw ms':>10} | "
              f"{'plain/exact':>11} | {'fastdtw/exact':>13} | {'same as DP':>10} | {'fastdtw nDTW err':>16}")
    print(header)
    print("-" * len(header))
    ok = True
    for n in args.sizes:
        query = np.cumsum(rng.normal(scale=0.25 / math.sqrt(3), size=(n, 3)), axis=0)
        reference = np.cumsum(rng.normal(scale=0.25 / math.sqrt(3), size=(n, 3)), axis=0)
        q_list, r_list = query.tolist(), reference.tolist()
        t_exact, v_exact = best_time(lambda q=query, r=reference: dtw(q, r), 7)
        t_plain, v_plain = best_time(lambda q=q_list, r=r_list: plain_dtw(q, r), 3 if n <= 250 else 1)
        t_fast, v_fast = best_time(lambda q=q_list, r=r_list: vlnce_fastdtw(q, r), 3)
        norm = n * SUCCESS_DISTANCE
        fast_err = math.exp(-v_fast / norm) - math.exp(-v_exact / norm)
        same = v_exact == v_plain
        ok &= same and t_exact < t_plain and t_exact < t_fast
        print(f"{n:>6} | {t_exact * 1e3:>9.2f} | {t_plain * 1e3:>11.1f} | {t_fast * 1e3:>10.1f} | "
              f"{t_plain / t_exact:>10.1f}x | {t_fast / t_exact:>12.1f}x | {str(same):>10} | "
              f"{fast_err:>16.2e}")
    print("OK: identical to the plain DP and faster than both" if ok else "FAILED: see the table")
    ok &= reward_episode(*args.episode, rng)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
