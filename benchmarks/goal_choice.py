"""Which goal an agent went to: does it fail by getting lost, or by walking to the wrong goal?

    python benchmarks/goal_choice.py <run dir> [<run dir> ...] [--split val_unseen]

A start of the rooms benchmark has ``goals_per_start`` goals at least ``goal_separation`` apart,
each with its own instructions, so an agent that reaches *a* goal without reading reaches the
instructed one about once in that many. For every run (its ``episodes.jsonl`` and ``config.json``)
this prints SR, how many failed episodes ended within the success radius of another goal of the
same start, the SR a goal picked at random would give with the same navigation
(reached-any-goal / goals per start), how far along the reference path a failed episode
stayed within 1 m of it before leaving it, and how often the episodes of one start that reached a
goal reached the same one ("same goal per start": the share going to the start's most frequent
goal, averaged over starts with at least 3 such episodes; ~1/3 for an agent that goes where each
instruction says, 1.0 for one that takes a start's habitual route whatever it reads). Last, the
share of episodes that ran to the step limit without a STOP, and the share that did so held in
place: the last ``HELD_STEPS`` positions all the same (walking into a door jamb, or turning on the
spot). And two figures of the route: the share of episodes whose path passes the reference path's
rooms in order and no others ("rooms match"), with the mean nDTW of those episodes and of the
others, where the path leaves the reference's rooms for another (the share of episodes that
part in a room of four doors or more, the hallway, and elsewhere; the rest match or stop short),
and the share whose first step forward lies within 45° of the reference path's first leg ("first
leg": did the agent make the instruction's first turn?). Last, where the nDTW goes: its mean over the
successes, the failures that stopped and those that ran to the limit, and the successes' median path
length (a success that searched the house first scores little nDTW); the mean over the failures at
the limit of the best nDTW any prefix of their path had (did they follow the route before they got
lost?), and nDTW and SR had every path been cut at step K of ``CUTS`` (as if the agent had stopped
there, ``vln.metrics.NDTWTracker`` step by step against the split's dense ``_gt`` locations).
"""

from __future__ import annotations

import argparse
import json
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from vln.experiment import EPISODES
from vln.io import read_jsonl
from vln.metrics import NDTWTracker
from vln.plugins.envs.rooms.dataset import dataset_dir, spec_from_config
from vln.plugins.envs.rooms.house import House, load_sidecar
from vln.plugins.envs.rooms.labels import first_turn
from vln.plugins.envs.vlnce.episodes import read_json_gz

SUCCESS_RADIUS = 3.0
HELD_STEPS = 200
CUTS = (60, 100, 150, 200, 300)


def _followed(reference: np.ndarray, path: np.ndarray, tolerance: float = 1.0) -> float:
    """Share of the reference path's length covered before the agent is first > tolerance off it."""
    dense = [reference[0]]
    for a, b in zip(reference[:-1], reference[1:], strict=True):
        n = max(1, int(np.linalg.norm(b - a) / 0.05))
        dense += [a + (b - a) * (t + 1) / n for t in range(n)]
    points = np.array(dense)
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))]
    progress = 0.0
    for q in path:
        gap = np.linalg.norm(points - q, axis=1)
        if gap.min() > tolerance:
            break
        progress = max(progress, along[gap.argmin()])
    return progress / max(along[-1], 1e-9)


def _rooms(house: House, path: np.ndarray) -> list[int]:
    """The rooms a path passes, in order, each run of one room once."""
    out: list[int] = []
    for room in house.room_at(path):
        if room >= 0 and (not out or out[-1] != room):
            out.append(int(room))
    return out


def _doors_where_parted(house: House, path_rooms: list[int], reference_rooms: list[int]) -> int | None:
    """How many doors the room has where the path leaves the reference's rooms for another (the
    last room both passed), None where it never does (the rooms match, or it stops short)."""
    k = 0
    while k < min(len(path_rooms), len(reference_rooms)) and path_rooms[k] == reference_rooms[k]:
        k += 1
    if k == 0 or k == len(path_rooms):
        return None
    return sum(reference_rooms[k - 1] in door.rooms for door in house.doors)


def _first_leg_kept(path: np.ndarray, reference: np.ndarray) -> bool:
    """Whether the path's first step forward lies within 45° of the reference's first leg."""
    moved = np.nonzero(np.linalg.norm(path[:, [0, 2]] - path[0, [0, 2]], axis=1) > 0.2)[0]
    if not len(moved):
        return False
    step = path[moved[0]] - path[0]
    return first_turn(reference, float(np.arctan2(-step[0], -step[2]))) == 0


def _mean(values: np.ndarray) -> float:
    return float(values.mean()) if len(values) else float("nan")


def _median(values: np.ndarray) -> float:
    return float(np.median(values)) if len(values) else float("nan")


def _start(episode: dict) -> tuple:
    return (episode["scene_id"], *np.round(episode["start_position"], 2))


def _goal(episode: dict) -> np.ndarray:
    return np.array(episode["goals"][0]["position"])[[0, 2]]


def analyse(run: Path, split: str) -> dict[str, float]:
    cfg = OmegaConf.create(json.loads((run / "config.json").read_text()))
    data_root = dataset_dir(Path(cfg.env.data_dir or cfg.data_dir).expanduser(), spec_from_config(cfg.env))
    episodes = {str(e["episode_id"]): e
                for e in read_json_gz(data_root / "episodes" / split / f"{split}.json.gz")["episodes"]}
    goals_of_start: dict[tuple, list[np.ndarray]] = defaultdict(list)
    for e in episodes.values():
        goal = _goal(e)
        if not any(np.linalg.norm(goal - g) < 1e-3 for g in goals_of_start[_start(e)]):
            goals_of_start[_start(e)].append(goal)
    dense = read_json_gz(data_root / "episodes" / split / f"{split}_gt.json.gz")
    rows = [r for r in read_jsonl(run / EPISODES) if r["split"] == split]
    success, wrong_goal, any_goal, followed, n_goals, limit, held = [], [], [], [], [], [], []
    rooms_match, first_leg, ndtw, best_prefix, parted = [], [], [], [], []
    cut: dict[int, list[tuple[float, bool]]] = {k: [] for k in CUTS}
    houses: dict[str, House] = {}
    reached_by_start: dict[tuple, list[int]] = defaultdict(list)
    for r in rows:
        e = episodes[str(r["episode_id"])]
        goals = np.array(goals_of_start[_start(e)])
        end = np.array(r["path"][-1])[[0, 2]]
        ok = r["metrics"]["sr"] > 0
        distances = np.linalg.norm(goals - end, axis=1)
        own = np.linalg.norm(goals - _goal(e), axis=1) < 1e-3
        other = distances[~own].min(initial=np.inf)
        if distances.min() <= SUCCESS_RADIUS:
            reached_by_start[_start(e)].append(int(distances.argmin()))
        success.append(ok)
        wrong_goal.append(not ok and other <= SUCCESS_RADIUS)
        any_goal.append(ok or other <= SUCCESS_RADIUS)
        n_goals.append(len(goals))
        limit.append(r["steps"] >= cfg.env.max_steps and not ok)
        tail = np.array(r["path"][-HELD_STEPS:])
        held.append(limit[-1] and bool((tail == tail[-1]).all()))
        reference, path = np.array(e["reference_path"]), np.array(r["path"])
        if not ok:
            followed.append(_followed(reference[:, [0, 2]], path[:, [0, 2]]))
        if e["scene_id"] not in houses:
            houses[e["scene_id"]] = House.from_sidecar(load_sidecar(data_root / "scenes" / e["scene_id"]))
        house = houses[e["scene_id"]]
        path_rooms, reference_rooms = _rooms(house, path), _rooms(house, reference)
        rooms_match.append(path_rooms == reference_rooms)
        parted.append(_doors_where_parted(house, path_rooms, reference_rooms))
        first_leg.append(_first_leg_kept(path, reference))
        ndtw.append(r["metrics"]["ndtw"])
        tracker = NDTWTracker(dense[str(r["episode_id"])]["locations"], SUCCESS_RADIUS)
        prefix = [tracker.add(q) for q in path]
        if limit[-1]:
            best_prefix.append(max(prefix))
        for k in CUTS:
            cut[k].append((prefix[min(k, len(prefix)) - 1], ok and len(prefix) <= k))
    fails = max(1, len(rows) - sum(success))
    ndtw, success, limit = np.array(ndtw), np.array(success), np.array(limit)
    lengths = np.array([r["metrics"]["pl"] for r in rows])
    habit = [Counter(r).most_common(1)[0][1] / len(r) for r in reached_by_start.values() if len(r) >= 3]
    return {
        "episodes": len(rows),
        "sr": float(np.mean(success)),
        "failed at another goal": sum(wrong_goal) / fails,
        "sr, goal picked at random": float(np.mean(any_goal) / np.mean(n_goals)),
        "failed: reference followed (median)": float(np.median(followed)) if followed else float("nan"),
        "same goal per start": float(np.mean(habit)) if habit else float("nan"),
        "at the step limit": float(np.mean(limit)),
        "held in place": float(np.mean(held)),
        "rooms match": float(np.mean(rooms_match)),
        "nDTW where they match": _mean(ndtw[np.array(rooms_match)]),
        "nDTW elsewhere": _mean(ndtw[~np.array(rooms_match)]),
        "parted in a room of 4+ doors": float(np.mean([d is not None and d >= 4 for d in parted])),
        "parted elsewhere": float(np.mean([d is not None and d < 4 for d in parted])),
        "first leg": float(np.mean(first_leg)),
        "nDTW of successes": _mean(ndtw[success]),
        "of stopped failures": _mean(ndtw[~success & ~limit]),
        "of failures at the limit": _mean(ndtw[limit]),
        "successes' path length (median)": _median(lengths[success]),
        "best prefix of failures at the limit": _mean(np.array(best_prefix)),
        **{f"cut at {k}: nDTW, SR": "{:.3f}, {:.3f}".format(*np.mean(cut[k], axis=0)) for k in CUTS},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--split", default="val_unseen")
    args = parser.parse_args()
    for run in args.runs:
        stats = analyse(run, args.split)
        print(f"{run}: " + ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                                     for k, v in stats.items()))


if __name__ == "__main__":
    main()
