"""vln.metrics against cases worked out by hand, an independent plain DP, fastdtw and the real blocks data."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from vln import metrics

BLOCKS_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "blocks-bisk2016"


def plain_dtw(query: list[list[float]], reference: list[list[float]]) -> float:
    """The textbook row-by-row DP (Ilharco et al. 2019, Eq. 1), the specification dtw() must match."""
    n, m = len(query), len(reference)
    table = [[math.inf] * (m + 1) for _ in range(n + 1)]
    table[0][0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            dx = query[i - 1][0] - reference[j - 1][0]
            dy = query[i - 1][1] - reference[j - 1][1]
            dz = query[i - 1][2] - reference[j - 1][2]
            cost = math.sqrt(dx * dx + dy * dy + dz * dz)
            table[i][j] = cost + min(table[i - 1][j - 1], table[i - 1][j], table[i][j - 1])
    return table[n][m]


coords = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)
paths = st.integers(min_value=1, max_value=40).flatmap(lambda n: arrays(np.float64, (n, 3), elements=coords))


# ---------------------------------------------------------------- DTW / nDTW by hand

def test_dtw_of_identical_paths_is_zero_and_ndtw_one() -> None:
    path = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0]]
    assert metrics.dtw(path, path) == 0.0
    assert metrics.ndtw(path, path) == 1.0


def test_dtw_skipping_a_reference_point() -> None:
    # Q = (0,0,0),(2,0,0) vs R = (0,0,0),(1,0,0),(2,0,0): costs q0 -> [0,1,2], q1 -> [2,1,0].
    # Best warping (0,0),(1,1),(1,2) (or (0,1)): 0 + 1 + 0 = 1.
    reference = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    query = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]
    assert metrics.dtw(query, reference) == pytest.approx(1.0)
    # Ilharco et al.: nDTW = exp(-DTW / (|R| d_th)) = exp(-1 / (3 * 3)).
    assert metrics.ndtw(query, reference) == pytest.approx(math.exp(-1.0 / 9.0))


def test_ndtw_parallel_offset_path() -> None:
    # Every point 1 m beside its reference point: DTW = 2 (the diagonal), nDTW = exp(-2 / (2 * 3)).
    reference = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    query = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]
    assert metrics.dtw(query, reference) == pytest.approx(2.0)
    assert metrics.ndtw(query, reference) == pytest.approx(math.exp(-1.0 / 3.0))


def test_ndtw_threshold_scales_the_normalisation() -> None:
    reference = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]
    query = [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]]
    assert metrics.ndtw(query, reference, success_distance=1.0) == pytest.approx(math.exp(-1.0))


def test_dtw_uses_all_three_coordinates() -> None:
    # (1, 2, 2) is 3 m from the origin: height counts, the cost is 3D.
    assert metrics.dtw([[1.0, 2.0, 2.0]], [[0.0, 0.0, 0.0]]) == pytest.approx(3.0)


def test_dtw_single_point_against_a_path_sums_all_costs() -> None:
    # One query point must be matched to every reference point: 0 + 1 + 2 + 3.
    reference = [[float(i), 0.0, 0.0] for i in range(4)]
    assert metrics.dtw([[0.0, 0.0, 0.0]], reference) == pytest.approx(6.0)
    assert metrics.dtw(reference, [[0.0, 0.0, 0.0]]) == pytest.approx(6.0)


def test_dtw_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError, match="query"):
        metrics.dtw(np.zeros((3, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="reference"):
        metrics.dtw(np.zeros((3, 3)), np.zeros((0, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        metrics.dtw([[0.0, math.nan, 0.0]], [[0.0, 0.0, 0.0]])


# ---------------------------------------------------------------- vectorised == plain DP

@settings(max_examples=150, deadline=None)
@given(paths, paths)
def test_vectorised_dtw_equals_plain_dp_exactly(query: np.ndarray, reference: np.ndarray) -> None:
    assert metrics.dtw(query, reference) == plain_dtw(query.tolist(), reference.tolist())


@settings(max_examples=50, deadline=None)
@given(paths, paths)
def test_dtw_symmetric_and_bounded_by_fastdtw(query: np.ndarray, reference: np.ndarray) -> None:
    fastdtw = pytest.importorskip("fastdtw").fastdtw
    exact = metrics.dtw(query, reference)
    assert metrics.dtw(reference, query) == exact
    # fastdtw returns the cost of *a* warping path, so it can only be >= the optimum.
    approx, _ = fastdtw(query, reference, dist=lambda a, b: float(np.linalg.norm(a - b)))
    assert exact <= approx + 1e-9 * max(1.0, approx)


def test_vectorised_dtw_equals_plain_dp_on_long_random_walks() -> None:
    rng = np.random.default_rng(7)
    query = np.cumsum(rng.normal(scale=0.25, size=(150, 3)), axis=0)
    reference = np.cumsum(rng.normal(scale=0.25, size=(60, 3)), axis=0)
    assert metrics.dtw(query, reference) == plain_dtw(query.tolist(), reference.tolist())


@settings(max_examples=100, deadline=None)
@given(paths, paths)
def test_the_growing_path_tracker_gives_ndtw_of_every_prefix_exactly(query: np.ndarray,
                                                                     reference: np.ndarray) -> None:
    """The per-step nDTW reward telescopes to the episode's nDTW only if each step's value is the
    metric's own, repeats merged as in ``episode_metrics``."""
    path = np.repeat(query, 2, axis=0)  # every position twice: turns in place
    tracker = metrics.NDTWTracker(reference)
    for i in range(len(path)):
        assert tracker.add(path[i]) == metrics.ndtw(metrics.merge_repeats(path[: i + 1]), reference)


# ---------------------------------------------------------------- episode metrics by hand

REFERENCE = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 1.0], [1.0, 0.0, 2.0]]
# Start, move 1 m, turn in place (repeated position), move 2 m.
AGENT = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 0.0, 2.0]]
GEODESIC = [4.0, 3.5, 3.5, 2.5]


def test_episode_metrics_successful_episode() -> None:
    m = metrics.episode_metrics(AGENT, REFERENCE, GEODESIC, called_stop=True, shortest_path_length=2.0)
    assert set(m) == set(metrics.VLN_METRICS)
    assert m["ne"] == 2.5
    assert m["sr"] == 1.0
    assert m["os"] == 1.0
    assert m["pl"] == pytest.approx(3.0)
    assert m["spl"] == pytest.approx(2.0 / 3.0)  # L / max(L, PL)
    # Merged Q = (0,0,0),(1,0,0),(1,0,2); worked DP table gives DTW = 1 (matches 0,0,1,0).
    assert m["ndtw"] == pytest.approx(math.exp(-1.0 / 12.0))
    assert m["sdtw"] == pytest.approx(math.exp(-1.0 / 12.0))


def test_episode_metrics_without_stop_only_keeps_oracle_and_ndtw() -> None:
    m = metrics.episode_metrics(AGENT, REFERENCE, GEODESIC, called_stop=False, shortest_path_length=2.0)
    assert (m["sr"], m["spl"], m["sdtw"]) == (0.0, 0.0, 0.0)
    assert m["os"] == 1.0
    assert m["ndtw"] == pytest.approx(math.exp(-1.0 / 12.0))


def test_success_is_strictly_below_three_metres() -> None:
    m = metrics.episode_metrics([[0.0, 0.0, 0.0]], REFERENCE, [3.0], called_stop=True,
                                shortest_path_length=3.0)
    assert m["sr"] == 0.0 and m["os"] == 0.0


def test_oracle_success_counts_a_point_passed_on_the_way() -> None:
    m = metrics.episode_metrics(AGENT, REFERENCE, [4.0, 2.9, 2.9, 5.0], called_stop=True,
                                shortest_path_length=2.0)
    assert (m["sr"], m["os"], m["ne"]) == (0.0, 1.0, 5.0)


def test_spl_is_capped_by_the_shortest_path_and_zero_length_success_scores_one() -> None:
    assert metrics.spl(1.0, 5.0, 2.0) == 1.0  # shorter than "shortest" (goal radius): capped at 1
    assert metrics.spl(1.0, 0.0, 0.0) == 1.0
    m = metrics.episode_metrics([[1.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]], [0.5], called_stop=True,
                                shortest_path_length=0.0)
    assert (m["spl"], m["pl"], m["ndtw"]) == (1.0, 0.0, 1.0)


def test_repeated_positions_are_merged_before_dtw() -> None:
    # Turning twice off the reference would otherwise pay the 1 m mismatch three times.
    reference = [[0.0, 0.0, 0.0]]
    turning = [[0.0, 0.0, 1.0]] * 3
    assert metrics.dtw(turning, reference) == pytest.approx(3.0)
    m = metrics.episode_metrics(turning, reference, [1.0] * 3, called_stop=True, shortest_path_length=0.0)
    assert m["ndtw"] == pytest.approx(math.exp(-1.0 / 3.0))
    assert metrics.merge_repeats([[0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0]]).tolist() == [
        [0, 0, 0], [1, 0, 0], [0, 0, 0]]


def test_episode_metrics_rejects_mismatched_geodesics() -> None:
    with pytest.raises(ValueError, match="geodesic_distances has 2 entries for a path of 4"):
        metrics.episode_metrics(AGENT, REFERENCE, [1.0, 2.0], called_stop=True, shortest_path_length=1.0)


def test_path_length_is_euclidean_in_3d() -> None:
    assert metrics.path_length([[0, 0, 0], [3, 4, 0], [3, 4, 12]]) == pytest.approx(17.0)
    assert metrics.path_length([[0, 0, 0]]) == 0.0


# ---------------------------------------------------------------- blocks and aggregation

def test_distance_error_in_block_lengths_ignores_height() -> None:
    side = metrics.BLOCK_SIDE
    goal = np.array([[0.0, 0.1, 0.0], [0.5, 0.1, 0.5]])
    final = np.array([[3 * side, 0.9, 4 * side], [0.5, 0.1, 0.5]])  # one block 3-4-5 off, y differs
    assert metrics.distance_error(final, goal) == pytest.approx(5.0)
    assert metrics.distance_error(goal, goal) == 0.0
    with pytest.raises(ValueError, match="block positions"):
        metrics.distance_error(final[:1], goal)


def test_summarize_means_and_distance_error_median() -> None:
    out = metrics.summarize([{"sr": 1.0, "distance_error": 1.0}, {"sr": 0.0, "distance_error": 2.0},
                             {"sr": 0.0, "distance_error": 9.0}])
    assert out == pytest.approx({"sr": 1 / 3, "distance_error": 4.0, "distance_error_median": 2.0})
    with pytest.raises(ValueError):
        metrics.summarize([])


@pytest.mark.skipif(not BLOCKS_DATA.is_dir(), reason="../shared/data/blocks-bisk2016 not present")
@pytest.mark.parametrize(("split", "mean", "median"), [("devset", 5.93, 5.69), ("testset", 6.23, 6.12)])
def test_stop_baseline_on_bisk_data_matches_published_figures(split: str, mean: float, median: float) -> None:
    # STOP leaves the world as it starts; each A0 instruction is one episode (Misra et al. 2017).
    records = []
    with gzip.open(BLOCKS_DATA / f"{split}.json.gz", "rt") as f:
        for line in f:
            world = json.loads(line)
            states = np.asarray(world["states"])
            for note in world["notes"]:
                if note["type"] == "A0":
                    err = metrics.distance_error(states[note["start"]], states[note["finish"]],
                                                 world["side_length"])
                    records += [{"distance_error": err}] * len(note["notes"])
    out = metrics.summarize(records)
    assert round(out["distance_error"], 2) == mean
    assert round(out["distance_error_median"], 2) == median
