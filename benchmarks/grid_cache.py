"""Scene loading with and without the navigation-grid cache (``env.grid_cache``), side by side.

    python benchmarks/grid_cache.py [--scenes 10] [--split train] [overrides...]

Every process that steps an environment loads each house it meets once: mesh, renderer and the
navigation grid, which ``NavGrid.from_mesh`` builds by casting rays and joining cells. A run of
the default loads each of the 38 training and val_unseen houses in its own process and again in
an evaluation worker. This loads the first ``--scenes`` houses of a split three ways, one after
the other in this process, forgetting every loaded scene between passes: without the cache, with
an empty cache folder (the build plus the write), and with the folder the second pass filled.
Seconds per house, the ratio against the first pass, and the folder's size on disk.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--split", default="train")
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()
    from dataclasses import replace

    from train import build_benchmark, compose

    from vln.plugins.envs.vlnce.env import scene_spec
    from vln.plugins.envs.vlnce.simulator import clear_scene_cache, load_scene

    bench = build_benchmark(compose(args.overrides))
    episodes, seen = [], set()
    for ep in bench.episodes(args.split):
        if ep.scene_path not in seen:
            seen.add(ep.scene_path)
            episodes.append(ep)
    episodes = episodes[:args.scenes]
    print(f"{platform.processor() or platform.machine()}, {len(episodes)} houses of {args.split}")
    with tempfile.TemporaryDirectory() as folder:
        passes = [("no cache", ""), ("empty cache (build + write)", folder), ("filled cache (read)", folder)]
        first = None
        for name, cache in passes:
            settings = replace(bench.settings, grid_cache=cache)
            clear_scene_cache()
            started = time.perf_counter()
            for ep in episodes:
                load_scene(scene_spec(ep, settings), settings.scene_cache)
            per_house = (time.perf_counter() - started) / len(episodes)
            first = first or per_house
            print(f"{name:30s} {per_house:6.3f} s a house  x{first / per_house:5.2f}")
        size = sum(p.stat().st_size for p in Path(folder).iterdir())
        print(f"cache folder: {size / 1e6:.1f} MB for {len(episodes)} houses")
    clear_scene_cache()


if __name__ == "__main__":
    main()
