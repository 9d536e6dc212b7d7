"""How a blocks-world agent ends its episodes: does it stop, wander, or rock between two cells?

    python benchmarks/blocks_behaviour.py <run dir> [<run dir> ...] [--split dev]

A greedy Markov policy that has learnt "undo the last move" (which the bandit's F1 shaping pays for
after every sampled wrong move) but not where the block should go moves it one cell and back until
the horizon; rocking where it started, it scores what STOP does, although it never stops. For every
run (its ``episodes.jsonl`` and ``config.json``) this prints, over the episodes of ``--split``: mean
steps, the share that ran to the horizon, that ended where they started, that spent their last 10
steps on at most two cells, that came within one block length of the goal at some step (the
instructed block's path against its goal), and of those the share that also ended there.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from vln.experiment import EPISODES
from vln.io import read_jsonl
from vln.plugins.envs.blocks.data import load_split, resolve_data_dir
from vln.plugins.envs.blocks.env import as_config

ROCKING_WINDOW = 10


def behaviour(run: Path, split: str) -> dict[str, float]:
    env = as_config(json.loads((run / "config.json").read_text())["env"])
    episodes = {e.episode_id: e for e in load_split(resolve_data_dir(env.data_dir, None), split)}
    records = [r for r in read_jsonl(run / EPISODES) if r.get("split") == split]
    if not records:
        raise SystemExit(f"{run / EPISODES}: no {split} episodes")
    steps, horizon_hit, still, rocking, near, near_end = [], 0, 0, 0, 0, 0
    for r in records:
        ep = episodes[r["episode_id"]]
        path = np.asarray(r["path"], dtype=float)[:, [0, 2]]
        to_goal = np.linalg.norm(path - ep.goal[ep.block], axis=1) / ep.side_length
        steps.append(int(r["steps"]))
        horizon_hit += int(r["steps"]) >= env.horizon
        still += bool(np.abs(path[-1] - path[0]).max() < 1e-6)
        tail = path[-ROCKING_WINDOW:]
        rocking += len(path) > ROCKING_WINDOW and len({tuple(np.round(p, 4)) for p in tail}) <= 2
        if to_goal.min() < 1.0:
            near += 1
            near_end += bool(to_goal[-1] < 1.0)
    n = len(records)
    return {"episodes": n, "mean steps": float(np.mean(steps)), "to horizon": horizon_hit / n,
            "ended at start": still / n, "rocking at the end": rocking / n,
            "came within 1 block of goal": near / n, "of those, ended there": near_end / max(near, 1)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--split", default="dev")
    args = parser.parse_args()
    rows = {run: behaviour(run, args.split) for run in args.runs}
    keys = list(next(iter(rows.values())))
    print("| run | " + " | ".join(keys) + " |")
    print("|---|" + "---:|" * len(keys))
    formats = {"episodes": ".0f", "mean steps": ".1f"}
    for run, row in rows.items():
        cells = [format(row[k], formats.get(k, ".2f")) for k in keys]
        print(f"| {run.name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
