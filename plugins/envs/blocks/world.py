"""Blocks-world dynamics and A* demonstrations, on plain numpy (N, 2) x-z position arrays.

The rules follow Misra's Unity simulator. A move translates one block by ``step`` (0.1) along x
(north +x, south -x) or z (east -z, west +z). It fails, leaving the state unchanged, when the
block's centre would leave the ground plane (2.5 x 2.5: the Unity plane scaled by 0.25, so blocks
can pass around the [-1, 1] area the corpus uses) or when its square would touch another block's
(centre distance within one side length plus 2 mm on both axes, the simulator's corner test).
Blocks the corpus placed closer than that can only be moved apart.

Demonstrations move only the block that differs, on the lattice of 0.1 steps through its start,
to the reachable lattice point closest to its goal; with these rules the demonstrations replayed
on dev give 0.35 / 0.30 block lengths (mean / median), the paper's figures.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

NUM_DIRECTIONS = 4
DIRECTION_NAMES = ("north", "south", "east", "west")
DIRECTIONS = np.array([[1, 0], [-1, 0], [0, -1], [0, 1]], dtype=np.int64)  # (x, z) per direction
_EPS = 1e-6
_FAR = 1 << 30


@dataclass(frozen=True)
class Rules:
    side: float  # block side length (0.1524 in the corpus)
    step: float = 0.1
    table_half: float = 1.25
    tolerance: float = 0.002


def action_of(block: int, direction: int) -> int:
    return block * NUM_DIRECTIONS + direction


def blocked(points: np.ndarray, others: np.ndarray, rules: Rules) -> np.ndarray:
    """For (..., 2) ``points``: off the table or touching one of ``others`` (M, 2)."""
    off = np.any(np.abs(points) > rules.table_half + _EPS, axis=-1)
    if others.shape[0] == 0:
        return off
    gap = np.abs(points[..., None, :] - others)  # (..., M, 2)
    touch = np.any(np.all(gap <= rules.side + rules.tolerance, axis=-1), axis=-1)
    return off | touch


def try_move(positions: np.ndarray, block: int, direction: int, rules: Rules) -> np.ndarray | None:
    """The new positions, or None when the move fails (no such block, table edge, collision)."""
    if not 0 <= block < positions.shape[0]:
        return None
    target = positions[block] + rules.step * DIRECTIONS[direction]
    if blocked(target, np.delete(positions, block, axis=0), rules):
        return None
    new = positions.copy()
    new[block] = target
    return new


def distance_error(positions: np.ndarray, goal: np.ndarray, side: float) -> float:
    """Sum over blocks of the x-z distance to the goal, in block lengths (the paper's metric)."""
    return float(np.linalg.norm(positions - goal, axis=1).sum() / side)


def plan_block(positions: np.ndarray, block: int, target: np.ndarray, rules: Rules, *,
               max_moves: int) -> list[int]:
    """Shortest move sequence taking ``block`` to the reachable lattice point closest to ``target``.

    A breadth-first flood fill (at most ``max_moves`` deep) finds which lattice points the block
    can reach around the others, hence which reachable one is closest to the target (ties go to
    the one fewer moves away, so a demonstration never wanders); A* with the Manhattan heuristic
    then finds a shortest path to it.
    """
    origin = positions[block]
    # the lattice through the block, clipped to the table: axis 0 is x, axis 1 is z
    lo = np.ceil((-rules.table_half - _EPS - origin) / rules.step).astype(np.int64)
    hi = np.floor((rules.table_half + _EPS - origin) / rules.step).astype(np.int64)
    xs = origin[0] + rules.step * np.arange(lo[0], hi[0] + 1)
    zs = origin[1] + rules.step * np.arange(lo[1], hi[1] + 1)
    start = (int(-lo[0]), int(-lo[1]))
    others = np.delete(positions, block, axis=0)
    reach_lim = rules.side + rules.tolerance
    near_x = (np.abs(xs[:, None] - others[None, :, 0]) <= reach_lim).astype(np.float32)
    near_z = (np.abs(zs[:, None] - others[None, :, 1]) <= reach_lim).astype(np.float32)
    free = (near_x @ near_z.T) == 0  # no other block near on both axes at once
    free[start] = True  # where the block is, even if the corpus placed it touching another

    depth = np.full(free.shape, -1, dtype=np.int64)
    depth[start] = 0
    frontier = np.zeros(free.shape, dtype=bool)
    frontier[start] = True
    for moves in range(1, max_moves + 1):  # wavefront: every cell one more move away
        grown = np.zeros_like(frontier)
        grown[1:] |= frontier[:-1]
        grown[:-1] |= frontier[1:]
        grown[:, 1:] |= frontier[:, :-1]
        grown[:, :-1] |= frontier[:, 1:]
        frontier = grown & free & (depth < 0)
        if not frontier.any():
            break
        depth[frontier] = moves
    reach = depth >= 0
    dist = np.hypot(xs[:, None] - target[0], zs[None, :] - target[1])
    dist[~reach] = np.inf
    closest = np.argwhere(dist <= dist.min() + 1e-9)
    goal = min((tuple(int(v) for v in c) for c in closest), key=lambda c: (depth[c], c))
    if goal == start:
        return []
    return [action_of(block, d) for d in _astar(reach, start, goal)]


def _astar(free: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> list[int]:
    """Directions of a shortest 4-connected path over ``free`` cells (goal known reachable).

    Of the many shortest paths, the L whose first leg runs along the axis with more of the way to
    go (x on a tie), turning only when that leg is done or blocked: the first move is then the
    instruction's main direction ("left of the BMW block" starts by going left) rather than the
    outcome of a tie-break. A* (Manhattan heuristic, searched from the goal) gives the cells of
    shortest paths their distance to the goal; the walk from the start steps to one a move nearer.
    """
    def h(c: tuple[int, int]) -> int:
        return abs(c[0] - start[0]) + abs(c[1] - start[1])

    to_goal = {goal: 0}
    heap = [(h(goal), 0, goal)]
    while heap:
        _, cost, cell = heapq.heappop(heap)
        if cost > to_goal[cell]:
            continue
        if cell == start:
            break
        for di, dj in DIRECTIONS:
            nxt = (cell[0] + int(di), cell[1] + int(dj))
            if not (0 <= nxt[0] < free.shape[0] and 0 <= nxt[1] < free.shape[1]) or not free[nxt]:
                continue
            if cost + 1 < to_goal.get(nxt, _FAR):
                to_goal[nxt] = cost + 1
                heapq.heappush(heap, (cost + 1 + h(nxt), cost + 1, nxt))
    directions: list[int] = []
    cell = start
    while cell != goal:
        left = np.subtract(goal, cell)
        # keep going while that still gets nearer; else toward the goal along the longer way left
        order = sorted(range(NUM_DIRECTIONS), key=lambda d: (
            not (directions and d == directions[-1] and DIRECTIONS[d] @ left > 0),
            -int(DIRECTIONS[d] @ np.sign(left)), -abs(int(DIRECTIONS[d] @ left)), d))
        for d in order:
            nxt = (cell[0] + int(DIRECTIONS[d][0]), cell[1] + int(DIRECTIONS[d][1]))
            if to_goal.get(nxt, _FAR) == to_goal[cell] - 1:
                break
        directions.append(d)
        cell = nxt
    return directions


def demonstration(start: np.ndarray, goal: np.ndarray, block: int, rules: Rules, *,
                  max_moves: int) -> tuple[list[int], np.ndarray]:
    """The A* moves of the differing block and the points it visits, start included."""
    actions = plan_block(start, block, goal[block], rules, max_moves=max_moves)
    points = [start[block].copy()]
    for a in actions:
        points.append(points[-1] + rules.step * DIRECTIONS[a % NUM_DIRECTIONS])
    return actions, np.array(points)


def expert_plan(positions: np.ndarray, goal: np.ndarray, block: int, rules: Rules, *,
                max_moves: int) -> list[int]:
    """What the expert does from any state: put back the blocks the agent displaced, then move
    ``block`` to its goal. Empty when no block can get closer, which is the expert's STOP."""
    displaced = np.linalg.norm(positions - goal, axis=1) > _EPS
    order = [int(b) for b in np.flatnonzero(displaced) if b != block]
    if displaced[block]:
        order.append(block)
    for b in order:
        moves = plan_block(positions, b, goal[b], rules, max_moves=max_moves)
        if moves:
            return moves
    return []
