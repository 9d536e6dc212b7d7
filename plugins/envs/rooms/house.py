"""Procedural houses: floor plans of named rooms joined by doorways, furnished with named, coloured objects.

Everything is an axis-aligned box in a y-up world (metres, floor at y = 0, x east, z south), because
that is what lets the simulator render these houses with a specialised box renderer instead of
general ray casting, and what keeps generation fast. The same boxes are written twice: as a glTF
scene (``.glb``, vertex colours, one node per room shell and per object so the scene graph names
what is what) and as a JSON sidecar the box renderer reads. A house is a pure function of its seed.

Walls are split along their centre line into two half-thickness boxes, one per room, so each room's
walls carry that room's colour from the inside: the agent can tell a kitchen from a bathroom by
looking, which is what makes "walk into the kitchen" something a policy can learn to ground.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vln.errors import UserError

Color = tuple[int, int, int]

WALL_THICKNESS = 0.12
DOOR_HEIGHT = 2.1
# Clearance used by the generator's own connectivity check; a little wider than the agent's
# radius so a room never ends up reachable only through a gap the nav grid might close.
_CHECK_RADIUS = 0.3
_CHECK_CELL = 0.1

COLORS: dict[str, Color] = {
    "red": (200, 35, 35),
    "blue": (35, 75, 210),
    "green": (40, 150, 55),
    "yellow": (235, 205, 35),
    "orange": (240, 130, 25),
    "purple": (125, 45, 165),
    "pink": (240, 125, 175),
    "white": (240, 240, 236),
    "black": (28, 28, 30),
    "grey": (125, 125, 128),
    "brown": (115, 70, 35),
    "teal": (20, 150, 150),
}

# (floor, wall) colour of each room type. Walls take one hue per type, far apart: with pastel
# off-whites five of the ten types differed by less than the per-room jitter (kitchen and living
# room by 10 of 255), so a 64x64 frame could not say which room it showed (docs/agents.md).
ROOM_STYLE: dict[str, tuple[Color, Color]] = {
    "kitchen": ((205, 205, 195), (235, 200, 80)),
    "bedroom": ((150, 108, 70), (110, 150, 230)),
    "bathroom": ((222, 236, 242), (80, 200, 200)),
    "living room": ((172, 128, 88), (230, 140, 70)),
    "hallway": ((138, 138, 140), (200, 200, 200)),
    "office": ((105, 98, 92), (110, 190, 100)),
    "dining room": ((160, 88, 60), (200, 80, 90)),
    "laundry room": ((188, 190, 205), (170, 120, 220)),
    "library": ((98, 60, 40), (140, 95, 60)),
    "playroom": ((118, 160, 205), (235, 120, 190)),
}
# Room types in a fixed order: the class ids of the room labels (``labels.RoomLabels``).
ROOM_TYPES: tuple[str, ...] = tuple(sorted(ROOM_STYLE))
CEILING_COLOR: Color = (245, 245, 245)
WOOD: Color = (110, 72, 42)
METAL: Color = (150, 150, 155)
LINEN: Color = (235, 235, 230)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: what both the ``.glb`` and the renderer sidecar are made of."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    color: Color
    kind: str  # floor | wall | ceiling | object
    room: int = -1
    object: int = -1


@dataclass
class Room:
    id: int
    type: str
    lo: tuple[float, float]  # (x, z) of the wall centre lines
    hi: tuple[float, float]

    def contains(self, x: np.ndarray, z: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return (
            (x >= self.lo[0] - margin)
            & (x <= self.hi[0] + margin)
            & (z >= self.lo[1] - margin)
            & (z <= self.hi[1] + margin)
        )

    @property
    def center(self) -> tuple[float, float]:
        return ((self.lo[0] + self.hi[0]) / 2, (self.lo[1] + self.hi[1]) / 2)


@dataclass
class Door:
    rooms: tuple[int, int]
    axis: str  # "x": the wall runs along x (door crossed moving in z); "z": wall runs along z
    line: float  # the wall's constant coordinate
    lo: float  # gap along the wall
    hi: float

    @property
    def center(self) -> tuple[float, float]:
        mid = (self.lo + self.hi) / 2
        return (mid, self.line) if self.axis == "x" else (self.line, mid)


@dataclass
class Object:
    """A named piece of furniture: ``phrase`` is how instructions refer to it ("tall green plant")."""

    id: int
    category: str
    color: str
    size: str  # "" or an adjective the geometry makes true (tall, small)
    room: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    front: tuple[float, float]  # unit (x, z) direction the object faces; where one stands to use it

    @property
    def phrase(self) -> str:
        return " ".join(w for w in (self.size, self.color, self.category) if w)

    def footprint_distance(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        dx = np.maximum(np.maximum(self.lo[0] - x, x - self.hi[0]), 0.0)
        dz = np.maximum(np.maximum(self.lo[2] - z, z - self.hi[2]), 0.0)
        return np.hypot(dx, dz)


@dataclass
class House:
    seed: int
    height: float
    rooms: list[Room]
    doors: list[Door]
    objects: list[Object]
    boxes: list[Box] = field(default_factory=list)

    @property
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        xs = [r.lo[0] for r in self.rooms] + [r.hi[0] for r in self.rooms]
        zs = [r.lo[1] for r in self.rooms] + [r.hi[1] for r in self.rooms]
        return (min(xs), min(zs)), (max(xs), max(zs))

    def room_at(self, points: np.ndarray) -> np.ndarray:
        """Room id of each (N, 3) point, -1 outside; a point in a doorway goes to the nearer centre."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        x, z = points[:, 0], points[:, 2]
        best = np.full(len(points), -1)
        best_d = np.full(len(points), np.inf)
        for room in self.rooms:
            inside = room.contains(x, z, margin=WALL_THICKNESS / 2)
            cx, cz = room.center
            d = np.where(inside, np.hypot(x - cx, z - cz), np.inf)
            # prefer the room whose rectangle strictly contains the point
            strict = room.contains(x, z)
            d = np.where(strict, d - 1e3, d)
            better = d < best_d
            best[better], best_d[better] = room.id, d[better]
        return best

    def describable(self, o: Object) -> bool:
        """Whether "the <phrase> in the <room>" picks out ``o`` alone (goals and landmarks must)."""
        return sum(1 for p in self.objects if p.room == o.room and p.phrase == o.phrase) == 1

    # ---- export ---------------------------------------------------------------------------------

    def sidecar(self) -> dict[str, Any]:
        """The JSON the box renderer and the instruction generator read next to the ``.glb``."""
        return {
            "format": "vln-boxes",
            "version": 1,
            "up_axis": "y",
            "seed": self.seed,
            "height": self.height,
            "boxes": [
                {
                    "min": list(b.lo),
                    "max": list(b.hi),
                    "color": list(b.color),
                    "kind": b.kind,
                    "room": b.room,
                    "object": b.object,
                }
                for b in self.boxes
            ],
            "rooms": [{"id": r.id, "type": r.type, "min": list(r.lo), "max": list(r.hi)} for r in self.rooms],
            "doors": [asdict(d) for d in self.doors],
            "objects": [{**asdict(o), "phrase": o.phrase} for o in self.objects],
        }

    @classmethod
    def from_sidecar(cls, side: dict[str, Any]) -> House:
        """The house a sidecar describes (``load_sidecar``), so what reads a generated dataset can
        ask its rooms and boxes what generation knew without regenerating it."""
        return cls(
            seed=int(side["seed"]),
            height=float(side["height"]),
            rooms=[Room(int(r["id"]), r["type"], tuple(r["min"]), tuple(r["max"])) for r in side["rooms"]],
            doors=[Door(tuple(d["rooms"]), d["axis"], d["line"], d["lo"], d["hi"]) for d in side["doors"]],
            objects=[Object(**{k: tuple(v) if isinstance(v, list) else v
                                  for k, v in o.items() if k != "phrase"}) for o in side["objects"]],
            boxes=[Box(tuple(b["min"]), tuple(b["max"]), tuple(b["color"]), b["kind"], b["room"], b["object"])
                   for b in side["boxes"]],
        )

    def to_scene(self) -> Any:
        import trimesh

        scene = trimesh.Scene()
        groups: dict[str, list[Box]] = {}
        for b in self.boxes:
            if b.object >= 0:
                o = self.objects[b.object]
                key = f"object_{o.id:03d}_{o.phrase.replace(' ', '_')}"
            elif b.room >= 0:
                key = f"room_{b.room:02d}_{self.rooms[b.room].type.replace(' ', '_')}"
            else:
                key = "ceiling"
            groups.setdefault(key, []).append(b)
        for name, boxes in groups.items():
            scene.add_geometry(_boxes_mesh(boxes), node_name=name, geom_name=name)
        return scene

    def save(self, glb_path: Path) -> Path:
        """Writes ``<name>.glb`` and its sidecar ``<name>.boxes.json``; returns the sidecar path."""
        from trimesh.exchange.gltf import export_glb

        glb_path = Path(glb_path)
        glb_path.write_bytes(export_glb(self.to_scene()))
        side = sidecar_path(glb_path)
        side.write_text(json.dumps(self.sidecar(), separators=(",", ":")))
        return side


def sidecar_path(glb_path: Path) -> Path:
    return Path(glb_path).with_suffix(".boxes.json")


def load_sidecar(glb_path: Path) -> dict[str, Any]:
    path = sidecar_path(glb_path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UserError(f"{path}: box sidecar of {glb_path} is missing") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path}: malformed box sidecar ({e})") from None


# Corner index triples of the 12 triangles of a box, outward-facing, 4 distinct vertices per side
# so vertex colours are exactly per-face colours after a glTF round trip.
_SIDES = (  # (axis, sign)
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 1),
    (2, -1),
    (2, 1),
)


def _box_arrays(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    verts, faces = [], []
    for axis, sign in _SIDES:
        u, v = [a for a in range(3) if a != axis]
        c = hi[axis] if sign > 0 else lo[axis]
        quad = []
        for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
            p = np.empty(3)
            p[axis] = c
            p[u] = hi[u] if du else lo[u]
            p[v] = hi[v] if dv else lo[v]
            quad.append(p)
        base = len(verts)
        verts.extend(quad)
        # (u, v, axis) is right-handed for axis 0 and 2 (y,z,x / x,y,z) and left-handed for axis 1
        right_handed = axis != 1
        outward = (sign > 0) == right_handed
        tri = [(0, 1, 2), (0, 2, 3)] if outward else [(0, 2, 1), (0, 3, 2)]
        faces.extend([(base + a, base + b, base + c) for a, b, c in tri])
    return np.asarray(verts), np.asarray(faces)


def _boxes_mesh(boxes: list[Box]) -> Any:
    import trimesh

    verts, faces, colors = [], [], []
    for b in boxes:
        v, f = _box_arrays(np.asarray(b.lo, float), np.asarray(b.hi, float))
        faces.append(f + sum(len(x) for x in verts))
        verts.append(v)
        colors.append(np.tile(np.array([*b.color, 255], np.uint8), (len(v), 1)))
    return trimesh.Trimesh(
        np.concatenate(verts), np.concatenate(faces), vertex_colors=np.concatenate(colors), process=False
    )


# ---- floor plan ---------------------------------------------------------------------------------

_ROOM_TYPES = (
    "kitchen",
    "bedroom",
    "bathroom",
    "living room",
    "office",
    "dining room",
    "laundry room",
    "library",
    "playroom",
)


@dataclass(frozen=True)
class HouseSpec:
    """The knobs of a house's size; defaults keep paths short enough for a CPU-trained agent.

    ``min_rooms`` / ``max_rooms`` count the named rooms; a hallway, when there is one, comes on top.
    """

    min_rooms: int = 5
    max_rooms: int = 6
    room_size: tuple[float, float] = (3.0, 4.6)
    hallway_width: tuple[float, float] = (1.6, 2.1)
    door_width: tuple[float, float] = (1.0, 1.3)
    hallway_prob: float = 0.6
    extra_door_prob: float = 0.35


def generate_house(seed: int, spec: HouseSpec = HouseSpec()) -> House:
    """The house of ``seed``: deterministic, connected, every room furnished."""
    if spec.min_rooms < 2 or spec.max_rooms < spec.min_rooms or spec.max_rooms > 8:
        raise UserError(
            f"rooms: house size range [{spec.min_rooms}, {spec.max_rooms}] must satisfy "
            f"2 <= min_rooms <= max_rooms <= 8"
        )
    rng = np.random.default_rng([seed, 0x40053])
    rooms, doors = _floor_plan(rng, spec)
    height = float(rng.uniform(2.5, 2.8))
    house = House(seed=seed, height=height, rooms=rooms, doors=doors, objects=[])
    house.boxes = _shell_boxes(house) + _furnish(house, rng)
    return house


def _split(rng: np.random.Generator, length: float, parts: int, lo: float) -> list[float]:
    """Cut points dividing ``length`` into ``parts`` pieces of at least ``lo`` each."""
    slack = length - parts * lo
    w = rng.dirichlet(np.full(parts, 3.0)) * slack + lo
    return [0.0, *np.cumsum(w).tolist()]


def _floor_plan(rng: np.random.Generator, spec: HouseSpec) -> tuple[list[Room], list[Door]]:
    n_rooms = int(rng.integers(spec.min_rooms, spec.max_rooms + 1))  # not counting a hallway
    hallway = bool(rng.random() < spec.hallway_prob) and n_rooms >= 3
    top = max(1, n_rooms // 2 + int(rng.integers(0, 2)) * (n_rooms % 2))
    bottom = n_rooms - top
    lo_size, hi_size = spec.room_size
    width = float(rng.uniform(lo_size, hi_size)) * max(top, bottom, 1)
    width = max(width, lo_size * max(top, bottom))
    depths = [float(rng.uniform(lo_size, hi_size)) for _ in range(2)]
    bands: list[tuple[float, float, int, str | None]] = []  # (z0, z1, parts, fixed type)
    z = 0.0
    bands.append((z, z + depths[0], top, None))
    z += depths[0]
    if hallway:
        hw = float(rng.uniform(*spec.hallway_width))
        bands.append((z, z + hw, 1, "hallway"))
        z += hw
    if bottom:
        bands.append((z, z + depths[1], bottom, None))
        z += depths[1]
    types = list(rng.permutation(_ROOM_TYPES))
    rooms: list[Room] = []
    for z0, z1, parts, fixed in bands:
        cuts = _split(rng, width, parts, lo_size * 0.9)
        cuts[-1] = width
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            kind = fixed if fixed is not None else str(types.pop())
            rooms.append(Room(len(rooms), kind, (round(a, 3), round(z0, 3)), (round(b, 3), round(z1, 3))))
    # centre the house on the origin so scenes of different sizes share a frame
    (x0, z0), (x1, z1) = (0.0, 0.0), (width, z)
    cx, cz = round((x0 + x1) / 2, 3), round((z0 + z1) / 2, 3)
    rooms = [Room(r.id, r.type, (r.lo[0] - cx, r.lo[1] - cz), (r.hi[0] - cx, r.hi[1] - cz)) for r in rooms]
    return rooms, _doors(rng, rooms, spec, hallway)


def _shared_edge(a: Room, b: Room) -> tuple[str, float, float, float] | None:
    """(axis, line, lo, hi) of the wall two rooms share, if any."""
    eps = 1e-6
    for axis, (ia, ib) in (("x", (1, 0)), ("z", (0, 1))):
        # axis "x": wall runs along x at constant z (index 1); overlap measured in x (index 0)
        del ib
        line_idx = ia
        run_idx = 1 - ia
        for la, lb in ((a.hi[line_idx], b.lo[line_idx]), (a.lo[line_idx], b.hi[line_idx])):
            if abs(la - lb) < eps:
                lo = max(a.lo[run_idx], b.lo[run_idx])
                hi = min(a.hi[run_idx], b.hi[run_idx])
                if hi - lo > eps:
                    return axis, la, lo, hi
    return None


def _doors(rng: np.random.Generator, rooms: list[Room], spec: HouseSpec, hallway: bool) -> list[Door]:
    min_edge = spec.door_width[0] + 0.6
    edges = []
    for i, a in enumerate(rooms):
        for b in rooms[i + 1 :]:
            shared = _shared_edge(a, b)
            if shared is not None and shared[3] - shared[2] >= min_edge:
                edges.append((a.id, b.id, shared))
    hall = next((r.id for r in rooms if r.type == "hallway"), None)
    # a spanning tree first (every room reachable), hallway edges preferred: houses read as houses
    order = list(rng.permutation(len(edges)))
    if hallway:
        order.sort(key=lambda k: 0 if hall in edges[k][:2] else 1)
    parent = list(range(len(rooms)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    chosen, rest = [], []
    for k in order:
        a, b, _ = edges[k]
        if find(a) != find(b):
            parent[find(a)] = find(b)
            chosen.append(k)
        else:
            rest.append(k)
    if len({find(r.id) for r in rooms}) != 1:
        raise UserError(f"rooms: floor plan is not connected (rooms {[r.type for r in rooms]})")
    chosen += [k for k in rest if rng.random() < spec.extra_door_prob]
    doors = []
    for k in sorted(chosen):
        a, b, (axis, line, lo, hi) = edges[k]
        w = float(rng.uniform(*spec.door_width))
        w = min(w, hi - lo - 0.6)
        start = float(rng.uniform(lo + 0.3, hi - 0.3 - w))
        doors.append(Door((a, b), axis, line, round(start, 3), round(start + w, 3)))
    return doors


def _shell_boxes(house: House) -> list[Box]:
    t = WALL_THICKNESS / 2
    h = house.height
    boxes: list[Box] = []
    for r in house.rooms:
        floor, wall = _jitter_style(house.seed, r)
        (x0, z0), (x1, z1) = r.lo, r.hi
        boxes.append(Box((x0, -0.05, z0), (x1, 0.0, z1), floor, "floor", room=r.id))
        # the four inner half-walls; axis "x" walls at z0 / z1, axis "z" walls at x0 / x1
        for axis, line, inward in (("x", z0, +1), ("x", z1, -1), ("z", x0, +1), ("z", x1, -1)):
            run = (x0, x1) if axis == "x" else (z0, z1)
            gaps = sorted(
                (d.lo, d.hi)
                for d in house.doors
                if r.id in d.rooms and d.axis == axis and abs(d.line - line) < 1e-6
            )
            a = line if inward > 0 else line - t
            b = line + t if inward > 0 else line
            cursor = run[0]
            pieces = []
            for g0, g1 in gaps:
                pieces.append((cursor, g0, 0.0, h))
                pieces.append((g0, g1, DOOR_HEIGHT, h))  # lintel
                cursor = g1
            pieces.append((cursor, run[1], 0.0, h))
            for s0, s1, y0, y1 in pieces:
                if s1 - s0 < 1e-6:
                    continue
                if axis == "x":
                    boxes.append(Box((s0, y0, a), (s1, y1, b), wall, "wall", room=r.id))
                else:
                    boxes.append(Box((a, y0, s0), (b, y1, s1), wall, "wall", room=r.id))
    (bx0, bz0), (bx1, bz1) = house.bounds
    boxes.append(Box((bx0, h, bz0), (bx1, h + 0.05, bz1), CEILING_COLOR, "ceiling"))
    return boxes


def _jitter_style(seed: int, room: Room) -> tuple[Color, Color]:
    rng = np.random.default_rng([seed, room.id, 0x57])
    floor, wall = ROOM_STYLE[room.type]

    def jit(c: Color) -> Color:
        r, g, b = (int(np.clip(v + rng.integers(-10, 11), 0, 255)) for v in c)
        return (r, g, b)

    return jit(floor), jit(wall)


# ---- furniture ----------------------------------------------------------------------------------

# Parts are built in a local frame: footprint [0, w] x [0, d] (x along the wall, z away from it),
# back against the wall at z = 0, facing +z. Each part: (x0, y0, z0, x1, y1, z1, colour).
Part = tuple[float, float, float, float, float, float, Color]


def _legs(w: float, d: float, h: float, c: Color, s: float = 0.06) -> list[Part]:
    return [(x, 0, z, x + s, h, z + s, c) for x in (0, w - s) for z in (0, d - s)]


def _sofa(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [
        (0, 0.08, 0, w, 0.45, d, c),
        (0, 0.45, 0, w, 0.85, 0.22, c),
        (0, 0.45, 0, 0.18, 0.65, d, c),
        (w - 0.18, 0.45, 0, w, 0.65, d, c),
        *_legs(w, d, 0.08, WOOD),
    ]


def _table(w: float, d: float, c: Color, rng: np.random.Generator, h: float = 0.75) -> list[Part]:
    return [(0, h - 0.05, 0, w, h, d, c), *_legs(w, d, h - 0.05, c)]


def _coffee_table(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return _table(w, d, c, rng, h=0.42)


def _dining_table(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    m = 0.5  # chairs on the long sides fill the outer margin of the footprint
    parts = [(p[0], p[1], p[2] + m, p[3], p[4], p[5] + m, p[6]) for p in _table(w, d - 2 * m, c, rng)]
    n = max(1, int((w - 0.2) // 0.6))
    for k in range(n):
        x = 0.1 + (w - 0.2) * (k + 0.5) / n - 0.2
        parts += [
            (x, 0, 0.05, x + 0.4, 0.45, 0.45, WOOD),
            (x, 0.45, 0.05, x + 0.4, 0.9, 0.1, WOOD),
            (x, 0, d - 0.45, x + 0.4, 0.45, d - 0.05, WOOD),
            (x, 0.45, d - 0.1, x + 0.4, 0.9, d - 0.05, WOOD),
        ]
    return parts


def _solid(h: float) -> Any:
    def build(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
        return [(0, 0, 0, w, h, d, c)]

    return build


def _shelf(w: float, d: float, c: Color, rng: np.random.Generator, h: float = 1.8) -> list[Part]:
    t = 0.04
    parts: list[Part] = [
        (0, 0, 0, t, h, d, c),
        (w - t, 0, 0, w, h, d, c),
        (0, 0, 0, w, h, 0.03, c),
        (0, h - t, 0, w, h, d, c),
    ]
    levels = max(2, int(h / 0.4))
    for k in range(levels):
        y = k * h / levels
        parts.append((t, y, 0, w - t, y + t, d, c))
        # a row of books on each shelf, in fixed muted colours so the shelf's own colour dominates
        book = ((90, 40, 40), (40, 60, 90), (60, 80, 50))[k % 3]
        parts.append((t + 0.05, y + t, 0.05, w * 0.6, y + t + 0.25, d - 0.05, book))
    return parts


def _tall_shelf(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return _shelf(w, d, c, rng, h=1.9)


def _short_shelf(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return _shelf(w, d, c, rng, h=0.9)


def _bed(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [
        (0, 0, 0, w, 1.0, 0.08, WOOD),
        (0, 0, 0, w, 0.3, d, WOOD),
        (0.05, 0.3, 0.08, w - 0.05, 0.5, d, LINEN),
        (0.05, 0.5, 0.6, w - 0.05, 0.56, d, c),
        (0.15, 0.5, 0.15, w - 0.15, 0.62, 0.5, LINEN),
    ]


def _plant(h: float) -> Any:
    def build(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
        pot = (150, 85, 55)
        parts: list[Part] = [(w * 0.2, 0, d * 0.2, w * 0.8, 0.3, d * 0.8, pot)]
        layers = 3 if h > 1.0 else 2
        for k in range(layers):
            y0 = 0.3 + (h - 0.3) * k / layers
            y1 = 0.3 + (h - 0.3) * (k + 1) / layers
            s = 0.5 - 0.12 * k
            parts.append((w * (0.5 - s), y0, d * (0.5 - s), w * (0.5 + s), y1, d * (0.5 + s), c))
        return parts

    return build


def _lamp(h: float) -> Any:
    def build(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
        m = w / 2
        return [
            (0.05, 0, 0.05, w - 0.05, 0.05, d - 0.05, METAL),
            (m - 0.025, 0.05, m - 0.025, m + 0.025, h - 0.3, m + 0.025, METAL),
            (0, h - 0.35, 0, w, h, d, c),
        ]

    return build


def _tv_stand(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.5, d, c), (w * 0.1, 0.5, 0.1, w * 0.9, 1.15, 0.16, (20, 20, 24))]


def _desk(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    dd = d - 0.5  # the chair in front is part of the desk
    x = w / 2 - 0.22
    return [
        (0, 0.72, 0, w, 0.77, dd, c),
        (0, 0, 0, 0.05, 0.72, dd, c),
        (w - 0.05, 0, 0, w, 0.72, dd, c),
        (x, 0, dd + 0.02, x + 0.44, 0.46, dd + 0.46, METAL),
        (x, 0.46, dd + 0.38, x + 0.44, 0.95, dd + 0.46, METAL),
    ]


def _toilet(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.8, 0.2, c), (0.05, 0, 0.2, w - 0.05, 0.42, d, c)]


def _sink(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    m = w / 2
    return [
        (m - 0.1, 0, 0, m + 0.1, 0.7, 0.25, c),
        (0, 0.7, 0, w, 0.88, d, c),
        (m - 0.03, 0.88, 0.02, m + 0.03, 1.05, 0.12, METAL),
    ]


def _bathtub(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.55, d, c)]


def _stove(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.88, d, c), (0.05, 0.88, 0.05, w - 0.05, 0.92, d - 0.05, (25, 25, 25))]


def _counter(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.86, d, c), (0, 0.86, 0, w, 0.92, d, (185, 185, 180))]


def _washer(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.85, d, c), (w * 0.25, 0.25, d, w * 0.75, 0.6, d + 0.01, (60, 60, 70))]


def _fireplace(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 1.1, d, c), (w * 0.25, 0, d, w * 0.75, 0.6, d + 0.01, (20, 15, 15))]


def _aquarium(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.7, d, c), (0.02, 0.7, 0.02, w - 0.02, 1.2, d - 0.02, (70, 150, 215))]


def _clock(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 1.9, d, c), (w * 0.15, 1.45, d, w * 0.85, 1.8, d + 0.01, LINEN)]


def _piano(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [
        (0, 0, 0, w, 1.25, 0.35, c),
        (0, 0.65, 0.35, w, 0.75, d, c),
        (0.05, 0.75, 0.35, w - 0.05, 0.78, d - 0.05, LINEN),
    ]


def _painting(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    y0 = 1.15
    h = min(0.8, w * 0.75)
    return [(0, y0, 0, w, y0 + h, 0.03, (45, 35, 30)), (0.05, y0 + 0.05, 0.03, w - 0.05, y0 + h - 0.05, d, c)]


def _television(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    y0 = 1.0
    return [
        (0, y0, 0, w, y0 + w * 0.58, d, c),
        (0.04, y0 + 0.04, d, w - 0.04, y0 + w * 0.58 - 0.04, d + 0.005, (15, 15, 20)),
    ]


def _rug(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0, 0, w, 0.015, d, c)]


def _chair(w: float, d: float, c: Color, rng: np.random.Generator) -> list[Part]:
    return [(0, 0.4, 0, w, 0.46, d, c), (0, 0.46, 0, w, 0.95, 0.06, c), *_legs(w, d, 0.4, c, 0.05)]


@dataclass(frozen=True)
class Kind:
    """A furniture category: its name, sizes, allowed colours and where it goes in a room."""

    category: str
    build: Any
    width: tuple[float, float]
    depth: tuple[float, float]
    colors: tuple[str, ...]
    wall: bool = True  # against a wall (else free-standing near the middle)
    size: str = ""
    mount: str = "floor"  # floor (an obstacle) | high (hung on a wall above 1 m) | flat (a rug, walked over)

    @property
    def height(self) -> float:
        """Top of the object at its largest footprint (builders' heights do not depend on the rng)."""
        parts = self.build(self.width[1], self.depth[1], (0, 0, 0), np.random.default_rng(0))
        return max(p[4] for p in parts)


_ALL = tuple(COLORS)
_BRIGHT = ("red", "blue", "green", "yellow", "orange", "purple", "pink", "teal")
_PLANT = ("green", "green", "green", "yellow", "red", "purple", "pink")
_FURN = (
    "red",
    "blue",
    "green",
    "yellow",
    "orange",
    "purple",
    "white",
    "black",
    "grey",
    "brown",
    "teal",
    "pink",
)

KINDS: dict[str, Kind] = {
    k.category if not k.size else f"{k.size} {k.category}": k
    for k in (
        Kind("sofa", _sofa, (1.6, 2.1), (0.8, 0.95), _FURN),
        Kind("armchair", _sofa, (0.8, 0.95), (0.8, 0.9), _FURN),
        Kind("coffee table", _coffee_table, (0.9, 1.2), (0.5, 0.65), _FURN, wall=False),
        Kind("dining table", _dining_table, (1.2, 1.8), (1.6, 1.9), _FURN, wall=False),
        Kind("table", _table, (0.8, 1.1), (0.6, 0.8), _FURN, wall=False),
        Kind("tv stand", _tv_stand, (1.1, 1.5), (0.4, 0.45), _FURN),
        Kind("plant", _plant(1.7), (0.45, 0.55), (0.45, 0.55), _PLANT, size="tall"),
        Kind("plant", _plant(0.75), (0.4, 0.45), (0.4, 0.45), _PLANT, size="small"),
        Kind("lamp", _lamp(1.65), (0.38, 0.42), (0.38, 0.42), _BRIGHT, size="tall"),
        Kind("lamp", _lamp(0.9), (0.3, 0.34), (0.3, 0.34), _BRIGHT, size="small"),
        Kind("bookshelf", _tall_shelf, (0.8, 1.3), (0.32, 0.38), _FURN, size="tall"),
        Kind("bookshelf", _short_shelf, (0.8, 1.3), (0.32, 0.38), _FURN, size="low"),
        Kind("bed", _bed, (1.4, 1.7), (1.95, 2.05), _BRIGHT + ("white", "grey")),
        Kind("nightstand", _solid(0.55), (0.42, 0.48), (0.38, 0.42), _FURN),
        Kind("wardrobe", _solid(2.0), (1.0, 1.5), (0.55, 0.62), _FURN),
        Kind("dresser", _solid(0.9), (1.0, 1.3), (0.45, 0.52), _FURN),
        Kind("desk", _desk, (1.2, 1.5), (1.1, 1.2), _FURN),
        Kind(
            "fridge",
            _solid(1.8),
            (0.68, 0.75),
            (0.65, 0.7),
            ("white", "grey", "black", "red", "blue", "teal"),
        ),
        Kind("stove", _stove, (0.6, 0.75), (0.6, 0.62), ("white", "grey", "black", "red")),
        Kind("counter", _counter, (1.4, 2.2), (0.6, 0.62), _FURN),
        Kind("cabinet", _solid(1.0), (0.8, 1.1), (0.42, 0.48), _FURN),
        Kind("toilet", _toilet, (0.4, 0.45), (0.65, 0.7), ("white", "black", "blue", "pink")),
        Kind("sink", _sink, (0.55, 0.65), (0.45, 0.5), ("white", "grey", "blue", "pink")),
        Kind("bathtub", _bathtub, (1.5, 1.7), (0.72, 0.8), ("white", "blue", "pink", "yellow", "teal")),
        Kind("washing machine", _washer, (0.6, 0.62), (0.6, 0.62), ("white", "grey", "black", "blue")),
        Kind("bench", _solid(0.45), (1.0, 1.4), (0.38, 0.42), _FURN),
        Kind("coat rack", _lamp(1.75), (0.4, 0.45), (0.4, 0.45), ("brown", "black", "white", "red", "blue")),
        Kind("fireplace", _fireplace, (1.1, 1.4), (0.38, 0.45), ("grey", "white", "brown", "black", "red")),
        Kind("aquarium", _aquarium, (0.9, 1.2), (0.4, 0.45), ("black", "white", "brown", "grey")),
        Kind("clock", _clock, (0.45, 0.55), (0.3, 0.35), ("brown", "black", "white", "red", "green")),
        Kind("piano", _piano, (1.4, 1.6), (0.6, 0.65), ("black", "white", "brown", "red")),
        Kind("toy chest", _solid(0.5), (0.8, 1.0), (0.45, 0.5), _BRIGHT),
        Kind("laundry basket", _solid(0.5), (0.45, 0.5), (0.4, 0.45), _BRIGHT + ("white",)),
        Kind("painting", _painting, (0.6, 1.1), (0.05, 0.05), _BRIGHT + ("white", "black"), mount="high"),
        Kind("television", _television, (0.9, 1.2), (0.06, 0.06), ("black", "grey", "white"), mount="high"),
        Kind("rug", _rug, (1.4, 2.2), (1.0, 1.6), _FURN, wall=False, mount="flat"),
        Kind("chair", _chair, (0.44, 0.48), (0.44, 0.48), _FURN),
        Kind("shower", _solid(2.1), (0.85, 0.95), (0.85, 0.95), ("teal", "white", "blue", "grey")),
        Kind("dryer", _washer, (0.6, 0.62), (0.6, 0.62), ("white", "grey", "black", "red")),
        Kind("dishwasher", _washer, (0.6, 0.62), (0.6, 0.62), ("white", "grey", "black")),
        Kind(
            "filing cabinet",
            _solid(1.3),
            (0.45, 0.5),
            (0.55, 0.62),
            ("grey", "black", "green", "blue", "white"),
        ),
        Kind("shoe rack", _short_shelf, (0.7, 0.9), (0.3, 0.34), _FURN),
        Kind("beanbag", _solid(0.45), (0.7, 0.8), (0.7, 0.8), _BRIGHT),
        Kind("sideboard", _solid(0.85), (1.4, 1.8), (0.45, 0.5), _FURN),
        Kind(
            "umbrella stand",
            _solid(0.6),
            (0.28, 0.32),
            (0.28, 0.32),
            ("black", "red", "blue", "green", "yellow"),
        ),
    )
}

# room type -> (required kinds, optional kinds); optional ones are drawn without replacement
FURNISHING: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "kitchen": (
        ("fridge", "stove", "counter"),
        (
            "table",
            "small plant",
            "tall plant",
            "cabinet",
            "tall lamp",
            "clock",
            "dishwasher",
            "chair",
            "painting",
        ),
    ),
    "bedroom": (
        ("bed",),
        (
            "nightstand",
            "wardrobe",
            "dresser",
            "tall lamp",
            "small lamp",
            "tall plant",
            "small plant",
            "armchair",
            "low bookshelf",
            "painting",
            "rug",
            "television",
            "chair",
        ),
    ),
    "bathroom": (
        ("toilet", "sink"),
        ("bathtub", "shower", "cabinet", "small plant", "laundry basket", "painting"),
    ),
    "living room": (
        ("sofa",),
        (
            "armchair",
            "coffee table",
            "tv stand",
            "tall plant",
            "small plant",
            "tall lamp",
            "tall bookshelf",
            "fireplace",
            "aquarium",
            "piano",
            "painting",
            "rug",
        ),
    ),
    "hallway": (
        (),
        (
            "tall plant",
            "small plant",
            "bench",
            "coat rack",
            "clock",
            "tall lamp",
            "cabinet",
            "painting",
            "shoe rack",
            "umbrella stand",
        ),
    ),
    "office": (
        ("desk",),
        (
            "tall bookshelf",
            "low bookshelf",
            "tall lamp",
            "small lamp",
            "tall plant",
            "armchair",
            "cabinet",
            "filing cabinet",
            "painting",
            "rug",
        ),
    ),
    "dining room": (
        ("dining table",),
        (
            "sideboard",
            "cabinet",
            "tall plant",
            "small plant",
            "tall lamp",
            "clock",
            "low bookshelf",
            "aquarium",
            "painting",
            "rug",
        ),
    ),
    "laundry room": (
        ("washing machine",),
        ("dryer", "laundry basket", "cabinet", "small plant", "tall lamp", "bench", "painting"),
    ),
    "library": (
        ("tall bookshelf",),
        (
            "low bookshelf",
            "armchair",
            "table",
            "tall lamp",
            "small lamp",
            "tall plant",
            "piano",
            "clock",
            "painting",
            "rug",
            "chair",
        ),
    ),
    "playroom": (
        ("toy chest",),
        (
            "table",
            "low bookshelf",
            "small lamp",
            "armchair",
            "tall plant",
            "small plant",
            "sofa",
            "beanbag",
            "rug",
            "painting",
            "television",
        ),
    ),
}


def _door_zones(house: House, room: Room) -> list[tuple[float, float, float, float]]:
    """(x0, z0, x1, z1) areas in front of each doorway of ``room`` that furniture must leave clear."""
    zones = []
    for d in house.doors:
        if room.id not in d.rooms:
            continue
        if d.axis == "x":
            zones.append((d.lo - 0.25, d.line - 0.9, d.hi + 0.25, d.line + 0.9))
        else:
            zones.append((d.line - 0.9, d.lo - 0.25, d.line + 0.9, d.hi + 0.25))
    return zones


def _overlaps(
    a: tuple[float, float, float, float], b: tuple[float, float, float, float], margin: float = 0.0
) -> bool:
    return not (
        a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1] or b[3] + margin <= a[1]
    )


def _furnish(house: House, rng: np.random.Generator) -> list[Box]:
    """Places objects room by room and returns their boxes (the objects go into ``house.objects``)."""
    free = _FreeSpace(house)
    boxes: list[Box] = []
    for room in house.rooms:
        required, optional = FURNISHING[room.type]
        area = (room.hi[0] - room.lo[0]) * (room.hi[1] - room.lo[1])
        n_optional = int(rng.integers(2, 5)) if room.type == "hallway" else int(rng.integers(3, 7))
        n_optional = min(n_optional, len(optional), max(2, int(area / 2.5)))
        # the largest required pieces first, while the walls are still free
        required = tuple(sorted(required, key=lambda k: -KINDS[k].width[0] * KINDS[k].depth[0]))
        picks = list(required) + [optional[i] for i in rng.choice(len(optional), n_optional, replace=False)]
        placed: list[tuple[tuple[float, float, float, float], str, float]] = []  # (rect, mount, height)
        used: set[str] = set()
        for key in picks:
            kind = KINDS[key]
            colors = [c for c in kind.colors if f"{kind.size} {c} {kind.category}" not in used]
            color = str(rng.choice(colors))
            for attempt in range(120 if key in required else 30):
                spot = _propose(house, room, kind, rng, smallest=attempt >= 60)
                if spot is None:
                    continue
                rect, front, w, d, rot, origin = spot
                if any(_clash(kind, rect, other) for other in placed):
                    continue
                if any(_overlaps(rect, z) for z in _door_zones(house, room)):
                    continue
                if kind.mount == "floor" and not free.try_block(rect):
                    continue
                placed.append((rect, kind.mount, kind.height))
                used.add(f"{kind.size} {color} {kind.category}")
                boxes += _add_object(house, room, kind, color, rect, front, w, d, rot, origin, rng)
                break
    return boxes


def _clash(
    kind: Kind,
    rect: tuple[float, float, float, float],
    other: tuple[tuple[float, float, float, float], str, float],
) -> bool:
    """Whether a new object may not go at ``rect``: rugs lie under furniture, pictures hang above
    anything lower than 1 m, everything else keeps a 25 cm gap."""
    o_rect, o_mount, o_height = other
    if kind.mount == "flat" or o_mount == "flat":
        return kind.mount == o_mount and _overlaps(rect, o_rect, 0.3)
    if kind.mount == "high" or o_mount == "high":
        low = o_height if kind.mount == "high" else kind.height
        return (kind.mount == o_mount or low > 1.0) and _overlaps(rect, o_rect, 0.1)
    return _overlaps(rect, o_rect, 0.25)


def _propose(house: House, room: Room, kind: Kind, rng: np.random.Generator, smallest: bool = False) -> Any:
    """A random spot for ``kind`` in ``room`` (``smallest``: at its smallest size, for a tight room)."""
    t = WALL_THICKNESS / 2 + 0.02
    w = kind.width[0] if smallest else float(rng.uniform(*kind.width))
    d = kind.depth[0] if smallest else float(rng.uniform(*kind.depth))
    (x0, z0), (x1, z1) = room.lo, room.hi
    x0, z0, x1, z1 = x0 + t, z0 + t, x1 - t, z1 - t
    if kind.wall:
        rot = int(rng.integers(4))  # 0: back on the north wall (z0) facing south, then clockwise from above
    else:
        rot = int(rng.integers(2)) * 1  # free-standing: only the orientation of the long side matters
    fw, fd = (w, d) if rot % 2 == 0 else (d, w)
    if x1 - x0 < fw + 0.05 or z1 - z0 < fd + 0.05:
        return None
    if kind.wall:
        if rot == 0:
            ox, oz = rng.uniform(x0, x1 - fw), z0
            front = (0.0, 1.0)
        elif rot == 1:
            ox, oz = x1 - fw, rng.uniform(z0, z1 - fd)
            front = (-1.0, 0.0)
        elif rot == 2:
            ox, oz = rng.uniform(x0, x1 - fw), z1 - fd
            front = (0.0, -1.0)
        else:
            ox, oz = x0, rng.uniform(z0, z1 - fd)
            front = (1.0, 0.0)
    else:
        cx, cz = room.center
        gap = 0.6 if smallest else 0.75  # walkway around a free-standing object
        if x1 - x0 < fw + 2 * gap or z1 - z0 < fd + 2 * gap:
            return None
        ox = float(np.clip(cx - fw / 2 + rng.uniform(-0.6, 0.6), x0 + gap, x1 - fw - gap))
        oz = float(np.clip(cz - fd / 2 + rng.uniform(-0.6, 0.6), z0 + gap, z1 - fd - gap))
        front = (0.0, 1.0) if rot == 0 else (1.0, 0.0)
        rot = 0 if rot == 0 else 3
    ox, oz = round(float(ox), 3), round(float(oz), 3)
    rect = (ox, oz, ox + fw, oz + fd)
    return rect, front, w, d, rot, (ox, oz)


def _add_object(
    house: House,
    room: Room,
    kind: Kind,
    color: str,
    rect: tuple[float, float, float, float],
    front: tuple[float, float],
    w: float,
    d: float,
    rot: int,
    origin: tuple[float, float],
    rng: np.random.Generator,
) -> list[Box]:
    oid = len(house.objects)
    boxes = []
    hi_y = 0.0
    for px0, py0, pz0, px1, py1, pz1, c in kind.build(w, d, COLORS[color], rng):
        # local (x along wall, z out of wall) -> world, for the 4 wall orientations
        corners = [_rotate(px, pz, w, d, rot) for px, pz in ((px0, pz0), (px1, pz1))]
        (ax, az), (bx, bz) = corners
        lo = (round(origin[0] + min(ax, bx), 4), round(float(py0), 4), round(origin[1] + min(az, bz), 4))
        hi = (round(origin[0] + max(ax, bx), 4), round(float(py1), 4), round(origin[1] + max(az, bz), 4))
        boxes.append(Box(lo, hi, (int(c[0]), int(c[1]), int(c[2])), "object", room=room.id, object=oid))
        hi_y = max(hi_y, float(py1))
    lo_y = min(b.lo[1] for b in boxes)
    house.objects.append(
        Object(
            oid,
            kind.category,
            color,
            kind.size,
            room.id,
            (rect[0], lo_y, rect[1]),
            (rect[2], round(hi_y, 4), rect[3]),
            front,
        )
    )
    return boxes


def _rotate(px: float, pz: float, w: float, d: float, rot: int) -> tuple[float, float]:
    """Local footprint point -> offset from the world footprint's min corner."""
    if rot == 0:  # back at north wall, facing +z
        return px, pz
    if rot == 1:  # back at east wall, facing -x: local z runs -x, local x runs +z
        return d - pz, px
    if rot == 2:  # back at south wall, facing -z
        return w - px, d - pz
    return pz, w - px  # back at west wall, facing +x


class _FreeSpace:
    """A coarse occupancy raster of the house used to keep every room and doorway connected."""

    def __init__(self, house: House) -> None:
        (x0, z0), (x1, z1) = house.bounds
        self.origin = (x0, z0)
        self.shape = (int(math.ceil((z1 - z0) / _CHECK_CELL)), int(math.ceil((x1 - x0) / _CHECK_CELL)))
        zs = z0 + (np.arange(self.shape[0]) + 0.5) * _CHECK_CELL
        xs = x0 + (np.arange(self.shape[1]) + 0.5) * _CHECK_CELL
        self.x, self.z = np.meshgrid(xs, zs)
        free = np.zeros(self.shape, bool)
        margin = WALL_THICKNESS / 2 + _CHECK_RADIUS
        for r in house.rooms:
            free |= (
                (self.x > r.lo[0] + margin)
                & (self.x < r.hi[0] - margin)
                & (self.z > r.lo[1] + margin)
                & (self.z < r.hi[1] - margin)
            )
        for d in house.doors:
            a, b = d.lo + _CHECK_RADIUS, d.hi - _CHECK_RADIUS
            if d.axis == "x":
                free |= (self.x > a) & (self.x < b) & (np.abs(self.z - d.line) < margin + 0.05)
            else:
                free |= (self.z > a) & (self.z < b) & (np.abs(self.x - d.line) < margin + 0.05)
        self.free = free
        self.doors = [self._cell(*d.center) for d in house.doors]

    def _cell(self, x: float, z: float) -> tuple[int, int]:
        return (int((z - self.origin[1]) / _CHECK_CELL), int((x - self.origin[0]) / _CHECK_CELL))

    def try_block(self, rect: tuple[float, float, float, float]) -> bool:
        """Blocks ``rect`` (inflated) if doorways and the rest of each room stay connected."""
        from scipy import ndimage

        r = _CHECK_RADIUS
        blocked = (
            (self.x > rect[0] - r) & (self.x < rect[2] + r) & (self.z > rect[1] - r) & (self.z < rect[3] + r)
        )
        trial = self.free & ~blocked
        labels, _ = ndimage.label(trial)
        door_labels = {int(labels[c]) for c in self.doors}
        if 0 in door_labels or len(door_labels) != 1:
            return False
        # nothing free may be cut off from the doorways (no unreachable pockets to sample starts in)
        main = door_labels.pop()
        if (trial & (labels != main)).sum() > 0.02 * trial.sum():
            return False
        self.free = trial & (labels == main)
        return True
