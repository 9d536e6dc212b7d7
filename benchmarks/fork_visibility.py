"""Where the routes from one start part, can the agent see the room its instruction goes to next?

    python benchmarks/fork_visibility.py [--split val_unseen] [--episodes 150] [override ...]

A start of the rooms benchmark has several goals (``goals_per_start``), so the expert's routes
from it share a first stretch and then part. README, Agents, finds that the agent takes one
habitual route per start: it does not choose at these partings by what the instruction says.
This measures how much of that choice the frames could settle. The expert plays every episode
of the split; a step is a *parting* when the agent stands on a shortest route to another goal of
its start (within 0.5 m of detour) and the expert's next corner towards its own goal lies more
than 45° away from the one towards that goal. At the first step of each parting the script asks
the box renderer which box every pixel shows (``BoxRenderer.box_ids``: each box of a generated
house belongs to one room) and reports whether the frame shows the room the expert's route
enters next, and whether any frame of the episode so far did. Where neither did, only the
instruction's words for the way (left, right, through the doorway...) can tell the routes apart.
Overrides are ``vln run``'s (``env.train_houses=100`` ...).
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

DETOUR = 0.5  # metres a position may add to a route and still be on it
APART = math.cos(math.radians(45))
SAMPLE = 0.25  # metres between the route points whose rooms are looked up
SHARES = np.array([1e-9, 0.01, 0.05])  # any pixel, 1 %, 5 % of the frame


def rooms_shown(box_room: np.ndarray, box_ids: np.ndarray) -> dict[int, float]:
    """Room -> the share of the frame's pixels that show it (``box_room``: each box's room)."""
    rooms, counts = np.unique(box_room[box_ids[box_ids >= 0]], return_counts=True)
    return dict(zip(rooms.tolist(), (counts / box_ids.size).tolist(), strict=True))


def house_rooms(scene_path: str, cache: dict[str, tuple[Any, np.ndarray]]) -> tuple[Any, np.ndarray]:
    """A generated scene's house and each of its boxes' room, read from its sidecar once."""
    from vln.plugins.envs.rooms.house import House, load_sidecar

    if scene_path not in cache:
        house = House.from_sidecar(load_sidecar(Path(scene_path)))
        cache[scene_path] = house, np.array([b.room for b in house.boxes])
    return cache[scene_path]


def next_room(grid: Any, house: Any, pos: np.ndarray, goal: np.ndarray) -> int:
    """The first room other than the current one along the shortest path (the goal's own room
    once the agent is in it)."""
    from vln.plugins.envs.rooms.sampling import densify

    corners = grid.shortest_path(pos, goal)
    rooms = house.room_at(densify(corners, SAMPLE) if len(corners) > 1 else pos)
    ahead = rooms[(rooms != rooms[0]) & (rooms >= 0)]
    return int(ahead[0]) if len(ahead) else int(house.room_at(goal)[0])


Other = tuple[np.ndarray, Any, float]  # another goal of the start, an expert of its own, its route length


def goals_by_start(episodes: Any) -> dict[tuple, dict[tuple, list[str]]]:
    """(scene, start) -> each goal of that start, in episode order -> its episodes' instructions."""
    goals: dict[tuple, dict[tuple, list[str]]] = defaultdict(lambda: defaultdict(list))
    for ep in episodes:
        goals[(ep.scene_id, tuple(ep.start_position))][tuple(ep.goal_position)].append(ep.instruction)
    return goals


def other_goals(env: Any, goals: dict[tuple, dict[tuple, list[str]]]) -> list[Other]:
    """The other goals of the start of the episode ``env`` has just reset to."""
    from vln.plugins.envs.vlnce.simulator import ShortestPathFollower

    ep, sim = env.episode, env.sim
    start = np.asarray(ep.start_position, dtype=np.float64)
    return [(np.asarray(g), ShortestPathFollower(sim, env.settings.expert_goal_radius),
             sim.grid.geodesic_distance(start, np.asarray(g)))
            for g in goals[(ep.scene_id, tuple(ep.start_position))] if g != tuple(ep.goal_position)]


def on_route(env: Any, start: np.ndarray, goal: np.ndarray, length: float) -> bool:
    """Whether the agent stands on a shortest route from ``start`` to ``goal`` (``length`` long)."""
    grid, pos = env.sim.grid, env.sim.state.position
    return grid.geodesic_distance(start, pos) + grid.geodesic_distance(pos, goal) <= length + DETOUR


def parting(env: Any, others: list[Other], start: np.ndarray) -> bool:
    """Whether the agent stands on another goal's route whose next corner lies more than 45° from
    the expert's."""
    pos = env.sim.state.position
    own = env.follower.waypoint(env.goal)
    if own is None:
        return False
    a = own - pos
    for goal, follower, length in others:
        if not on_route(env, start, goal, length):
            continue
        corner = follower.waypoint(goal)
        if corner is None:
            continue
        b = corner - pos
        cos = (a[0] * b[0] + a[2] * b[2]) / (math.hypot(a[0], a[2]) * math.hypot(b[0], b[2]) + 1e-9)
        if cos < APART:
            return True
    return False


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--split", default="val_unseen")
    parser.add_argument("--episodes", type=int, default=150)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()

    from train import build_benchmark, compose

    from vln.progress import progress

    env = build_benchmark(compose(args.overrides)).make_env(args.split).unwrapped
    goals = goals_by_start(env.episodes)
    count = min(args.episodes, len(env.episodes))
    onsets = 0
    in_view = np.zeros(len(SHARES))  # partings where the next room fills at least each share
    seen = np.zeros(len(SHARES))
    houses: dict[str, tuple[Any, np.ndarray]] = {}
    with progress(count, "expert episodes") as bar:
        for _ in range(count):
            _, info = env.reset()
            ep, sim = env.episode, env.sim
            house, box_room = house_rooms(sim.scene.spec.path, houses)
            start = np.asarray(ep.start_position, dtype=np.float64)
            others = other_goals(env, goals)
            before: dict[int, float] = {}  # room -> the largest share of a frame it filled so far
            was_parting = False
            while True:
                now = rooms_shown(box_room, sim.scene.renderer.box.box_ids(sim.eye, sim.state.heading,
                                                                           sim.sensors.rgb_camera))
                is_parting = parting(env, others, start)
                if is_parting and not was_parting:
                    target = next_room(sim.grid, house, sim.state.position, env.goal)
                    onsets += 1
                    share = now.get(target, 0.0)
                    in_view += share >= SHARES
                    seen += max(share, before.get(target, 0.0)) >= SHARES
                was_parting = is_parting
                for room, share in now.items():
                    before[room] = max(share, before.get(room, 0.0))
                _, _, terminated, truncated, info = env.step(info["expert_action"])
                if terminated or truncated:
                    break
            bar.advance()
    env.close()
    print(f"# {platform.machine()}, Python {platform.python_version()}; split {args.split}, "
          f"{count} expert episodes, overrides {args.overrides or 'none'}")
    print(f"partings: {onsets} ({onsets / count:.2f} per episode)")
    print("| the next room fills at least | in view at the parting | in view then or earlier |")
    print("|---|---:|---:|")
    for share, now, ever in zip(SHARES, in_view / max(onsets, 1), seen / max(onsets, 1), strict=True):
        label = "one pixel" if share == SHARES[0] else f"{share:.0%} of the frame"
        print(f"| {label} | {now:.2f} | {ever:.2f} |")


if __name__ == "__main__":
    main()
