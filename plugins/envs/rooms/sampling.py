"""Episodes of one house: start poses, goals next to named objects, geodesic paths, expert actions.

Goals are the standing spots in front of objects whose description is unique in their room, so the
instruction "stop next to the blue lamp in the kitchen" picks out exactly one place. Each start gets
``goals_per_start`` goals, pairwise further apart than twice the success radius, and starts are
spread over every room, so the goal cannot be guessed from where the agent stands: only the
instruction says which one it is.

Geodesic distances come from the simulator's own ``NavGrid`` (built from the very file it loads,
with its agent size) and the expert's steps from the simulator's own motion model (``move``, with
sliding), so every episode is one the simulator can play and its expert can finish. The reference
path is planned on a second grid for an agent ``clearance`` wider, which keeps it in the middle
of doorways and off furniture corners, as a person walks; the ``_gt`` follower pursues it.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from vln.errors import UserError
from vln.plugins.envs.rooms.house import House, Object

STOP, FORWARD, LEFT, RIGHT = 0, 1, 2, 3


@dataclass(frozen=True)
class PathSpec:
    min_length: float = 5.0
    max_length: float = 14.0
    cross_room_prob: float = 0.85  # chance a path must end in another room than it starts in
    goals_per_start: int = 3
    goal_separation: float = 6.0
    expert_goal_radius: float = 0.5
    max_steps: int = 500


@dataclass
class PathSample:
    start: np.ndarray  # (3,)
    heading: float  # radians about +y, 0 = facing -z
    goal: Object
    goal_position: np.ndarray  # (3,)
    path: np.ndarray  # (K, 3) corners of the planned shortest path (the R2R ``reference_path``)
    locations: np.ndarray  # (M, 3) where the expert stood after each forward step (``_gt`` locations)
    geodesic: float
    actions: list[int]  # the expert's, ending with STOP
    start_room: int

    @property
    def rotation(self) -> list[float]:
        """Quaternion [x, y, z, w] of the heading about +y (the R2R_VLNCE ``start_rotation``)."""
        return [0.0, math.sin(self.heading / 2), 0.0, math.cos(self.heading / 2)]


def _stand_points(o: Object) -> Iterator[np.ndarray]:
    """Where one could stand to use ``o``, in the order ``goal_spots`` tries them: in front of it,
    beside it, behind it, each at three gaps."""
    cx, cz = (o.lo[0] + o.hi[0]) / 2, (o.lo[2] + o.hi[2]) / 2
    half = np.array([(o.hi[0] - o.lo[0]) / 2, (o.hi[2] - o.lo[2]) / 2])
    fronts = [o.front, (o.front[1], o.front[0]), (-o.front[1], -o.front[0]), (-o.front[0], -o.front[1])]
    for fx, fz in fronts:
        for gap in (0.45, 0.65, 0.85):
            yield np.array([cx + fx * (half[0] + gap), 0.0, cz + fz * (half[1] + gap)])


def goal_spots(house: House, grid: Any) -> dict[int, np.ndarray]:
    """Where to stand for each describable object: in front of it, else beside it, on the floor."""
    spots: dict[int, np.ndarray] = {}
    for o in house.objects:
        if not house.describable(o):
            continue
        for p in _stand_points(o):
            if house.room_at(p)[0] == o.room and grid.is_navigable(p[None])[0]:
                spots[o.id] = grid.snap(p)
                break
    return spots


def goal_object(house: House, goal: np.ndarray, tolerance: float = 0.05) -> int:
    """The id of the object whose spot (``goal_spots``) is ``goal``: episodes keep only the position.

    Over 950 goals of the default dataset the goal's own stand point lay within 1e-4 m of it and
    every other describable object's of its room at least 0.026 m away."""
    room = int(house.room_at(np.asarray(goal, dtype=np.float64)[None])[0])
    best, best_distance = -1, tolerance
    for o in house.objects:
        if o.room != room or not house.describable(o):
            continue
        distance = min(math.hypot(p[0] - goal[0], p[2] - goal[2]) for p in _stand_points(o))
        if distance < best_distance:
            best, best_distance = o.id, distance
    if best < 0:
        raise UserError(f"no object of room {room} of house {house.seed} has its standing spot at the goal "
                        f"{[round(float(v), 3) for v in goal]}")
    return best


class Planner:
    """Reference paths on the wide-agent grid: its Dijkstra chain simplified to within half a cell.

    Line-of-sight shortening (what ``NavGrid.shortest_path`` does) costs more than everything else
    in generation together; simplifying the chain to within half a cell keeps the path at least
    ``clearance`` minus that from anything the simulated agent can bump into, which is all a
    reference path needs. Shortest-path trees are cached per goal: each goal serves many starts.
    """

    def __init__(self, grid: Any) -> None:
        self.grid = grid
        self._pred: dict[int, np.ndarray] = {}

    def shortest_path(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        from scipy.sparse.csgraph import dijkstra

        g = self.grid
        na, nb = (int(g.node_of(np.asarray(p, float).reshape(1, 3))[0]) for p in (a, b))
        if na < 0 or nb < 0:
            return np.zeros((0, 3))
        pred = self._pred.get(nb)
        if pred is None:
            _, pred = dijkstra(g.graph, directed=False, indices=nb, return_predecessors=True)
            self._pred[nb] = pred
        nodes = [na]
        while nodes[-1] != nb:
            nxt = int(pred[nodes[-1]])
            if nxt < 0:
                return np.zeros((0, 3))
            nodes.append(nxt)
        chain = np.vstack([np.asarray(a, float), g.positions[nodes[1:-1]], np.asarray(b, float)])
        return chain[simplify(chain[:, [0, 2]], 0.5 * g.cell_size)]


def simplify(xz: np.ndarray, eps: float) -> list[int]:
    """Ramer-Douglas-Peucker: indices of a polyline's corners, the rest within ``eps`` of it."""
    keep = np.zeros(len(xz), dtype=bool)
    keep[[0, -1]] = True
    stack = [(0, len(xz) - 1)]
    while stack:
        i, j = stack.pop()
        if j <= i + 1:
            continue
        a, ab = xz[i], xz[j] - xz[i]
        n = float(np.hypot(*ab))
        pts = xz[i + 1 : j]
        if n < 1e-9:
            d = np.hypot(pts[:, 0] - a[0], pts[:, 1] - a[1])
        else:
            d = np.abs(ab[0] * (pts[:, 1] - a[1]) - ab[1] * (pts[:, 0] - a[0])) / n
        k = int(np.argmax(d))
        if d[k] > eps:
            m = i + 1 + k
            keep[m] = True
            stack += [(i, m), (m, j)]
    return np.flatnonzero(keep).tolist()


def expert_actions(
    sim: Any, goal: np.ndarray, path: np.ndarray, spec: PathSpec, lookahead: float = 0.35
) -> tuple[list[int], list[list[float]]]:
    """The ``_gt`` follower: pure pursuit of a point ``lookahead`` metres ahead on ``path``.

    Run on ``sim`` from its current pose; steps with the simulator's own ``move``. It stops once
    within ``expert_goal_radius`` (geodesic) of the goal, VLN-CE's oracle radius and the rule of
    the simulator's own expert. Planning once per episode rather than per step is what keeps
    generating a benchmark under a minute. Returns the actions (ending with STOP if it arrived)
    and the positions visited (start included).
    """
    state = sim.state
    turn = float(sim.turn)  # radians
    dense = densify(np.asarray(path, dtype=np.float64), 0.05)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    idx = 0
    actions: list[int] = []
    locations = [state.position.tolist()]
    while len(actions) < spec.max_steps - 1:
        pos = state.position
        window = dense[idx : idx + 40]
        idx += int(np.argmin(np.hypot(window[:, 0] - pos[0], window[:, 2] - pos[2])))
        if (
            arc[-1] - arc[idx] < 1.0
            and math.hypot(goal[0] - pos[0], goal[2] - pos[2]) <= spec.expert_goal_radius
            and sim.grid.geodesic_distance(pos, goal) <= spec.expert_goal_radius
        ):
            actions.append(STOP)
            break
        target = dense[min(int(np.searchsorted(arc, arc[idx] + lookahead)), len(dense) - 1)]
        want = math.atan2(-(target[0] - pos[0]), -(target[2] - pos[2]))
        diff = (want - state.heading + math.pi) % (2 * math.pi) - math.pi
        action = FORWARD if abs(diff) <= turn / 2 + 1e-9 else (LEFT if diff > 0 else RIGHT)
        sim.step(action)
        actions.append(action)
        if action == FORWARD:
            if np.linalg.norm(state.position - pos) < 1e-6:
                break  # stuck: the caller sees it did not arrive and drops the path
            locations.append(state.position.tolist())
    return actions, locations


def densify(path: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` metres (at most) along a polyline, its ends included."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, int(math.ceil(s[-1] / step)))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, path[:, k]) for k in range(3)], axis=1)


def sample_paths(
    house: House,
    sim: Any,
    planner: Any,
    rng: np.random.Generator,
    n_paths: int,
    spec: PathSpec,
    exclude: set[tuple[tuple[int, int], int]] | None = None,
) -> list[PathSample]:
    """At least ``n_paths`` paths (whole starts), starts cycling over the rooms, exactly
    ``goals_per_start`` goals per start.

    The goals of one start are at least ``goal_separation`` apart (geodesic): no place lies within
    the 3 m success radius of two of them, so an agent that ignores the instruction succeeds on at
    most 1 / ``goals_per_start`` of them whatever it learns about houses.

    ``sim`` is a ``vln.plugins.envs.vlnce.simulator.Simulator`` on the house's scene; ``planner``
    a ``NavGrid`` of the same scene for a wider agent (see the module doc). ``exclude`` holds
    (start cell, goal object) pairs already used by another split of the same house, so val_seen
    never repeats a train path; it is updated with the pairs used here.
    """
    grid = sim.grid
    paths = Planner(planner)
    spots = goal_spots(house, planner)
    if not spots:
        return []
    goal_ids = sorted(spots)
    goal_pts = np.stack([spots[i] for i in goal_ids])
    goal_rooms = np.array([house.objects[i].room for i in goal_ids])
    fields: dict[int, np.ndarray] = {}

    def separation(a: int, b: int) -> float:
        """Geodesic distance between two goals on the simulator's grid (the one SR is measured on)."""
        if b not in fields:
            fields[b] = grid.geodesic_distances(goal_pts, goal_pts[b])
        return float(fields[b][a])

    used = exclude if exclude is not None else set()
    out: list[PathSample] = []
    rooms = [r.id for r in house.rooms]
    room_cycle = list(rng.permutation(rooms))
    attempts = 0
    # a house too small for enough separated goals gives up early; the others' surplus covers it
    while len(out) < n_paths and attempts < 8 * n_paths + 30:
        attempts += 1
        want_room = int(room_cycle[attempts % len(room_cycle)])
        start = _sample_start(house, planner, rng, want_room)
        if start is None:
            continue
        start_room = int(house.room_at(start)[0])
        dists = grid.geodesic_distances(goal_pts, start)
        ok = (dists >= spec.min_length) & (dists <= spec.max_length)
        if not ok.any():
            continue
        cell = _cell_key(start)
        need = spec.goals_per_start
        chosen: list[int] = []
        for k in rng.permutation(np.flatnonzero(ok)):
            if len(chosen) == need:
                break
            if goal_rooms[k] == start_room and rng.random() < spec.cross_room_prob:
                continue
            if (cell, goal_ids[k]) in used:
                continue
            if any(separation(k, j) < spec.goal_separation for j in chosen):
                continue
            chosen.append(int(k))
        if len(chosen) < need:
            continue  # a start whose goals could be told apart without the instruction is no use
        heading = float(rng.uniform(-math.pi, math.pi))
        samples = [
            _make_path(
                house, sim, paths, start, heading, goal_ids[k], goal_pts[k], float(dists[k]), start_room, spec
            )
            for k in chosen
        ]
        if all(p is not None for p in samples):
            used.update((cell, goal_ids[k]) for k in chosen)
            out += samples
    return out


def _cell_key(p: np.ndarray) -> tuple[int, int]:
    """Identity of a start up to 0.5 m, so two splits never share a start/goal pair."""
    return (int(math.floor(p[0] / 0.5)), int(math.floor(p[2] / 0.5)))


def _sample_start(house: House, grid: Any, rng: np.random.Generator, room: int) -> np.ndarray | None:
    """A navigable point well inside ``room``: not in a doorway, where its room would be ambiguous."""
    r = house.rooms[room]
    for _ in range(20):
        x = rng.uniform(r.lo[0] + 0.3, r.hi[0] - 0.3)
        z = rng.uniform(r.lo[1] + 0.3, r.hi[1] - 0.3)
        p = np.array([x, 0.0, z])
        if not grid.is_navigable(p[None])[0]:
            continue
        if any(math.hypot(x - d.center[0], z - d.center[1]) < 1.0 for d in house.doors):
            continue
        return grid.snap(p)
    return None


def _make_path(
    house: House,
    sim: Any,
    planner: Planner,
    start: np.ndarray,
    heading: float,
    goal_id: int,
    goal: np.ndarray,
    geodesic: float,
    start_room: int,
    spec: PathSpec,
) -> PathSample | None:
    path = planner.shortest_path(start, goal)
    if len(path) < 2:
        return None
    sim.reset(start, heading)
    actions, locations = expert_actions(sim, goal, path, spec)
    # the expert must really arrive: an episode whose expert fails would teach the wrong thing
    end = sim.state.position
    if actions[-1] != STOP or sim.grid.geodesic_distance(end, goal) > spec.expert_goal_radius:
        return None
    return PathSample(
        start=np.asarray(start, float),
        heading=heading,
        goal=house.objects[goal_id],
        goal_position=np.asarray(goal, float),
        path=path,
        locations=np.asarray(locations, float),
        geodesic=geodesic,
        actions=actions,
        start_room=start_room,
    )
