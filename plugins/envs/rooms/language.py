"""Route instructions generated from a path through a house, in the style of R2R.

An instruction is built from what an annotator walking the path would see: the room it starts in
(and what stands next to the start), the way to turn first, the doorways it goes through and on
which side they are, the rooms it enters (with a size when that tells them apart), the turns, how
far the long straight stretches are, a few objects it passes (with their colours, on which side),
and the object to stop at, named with its colour and room, sometimes with a neighbour and the side
it ends up on. Several phrasings of one path differ in wording (synonyms, sentence structure) and
in which details they keep, as R2R's three annotators do. Every phrasing names the goal object and
its room: the goal is always recoverable from the text and never from the start alone.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vln.plugins.envs.rooms.house import House, Object
from vln.plugins.envs.rooms.sampling import simplify

ROOM_WORDS: dict[str, tuple[str, ...]] = {
    "kitchen": ("kitchen",),
    "bedroom": ("bedroom",),
    "bathroom": ("bathroom", "washroom"),
    "living room": ("living room", "lounge", "sitting room"),
    "hallway": ("hallway", "hall", "corridor"),
    "office": ("office", "study"),
    "dining room": ("dining room", "dining area"),
    "laundry room": ("laundry room", "utility room"),
    "library": ("library", "reading room"),
    "playroom": ("playroom", "games room"),
}
NOUN_WORDS: dict[str, tuple[str, ...]] = {
    "sofa": ("sofa", "couch", "settee"),
    "armchair": ("armchair", "easy chair"),
    "coffee table": ("coffee table",),
    "dining table": ("dining table", "dinner table"),
    "table": ("table",),
    "tv stand": ("tv stand", "television stand", "media console"),
    "plant": ("plant", "potted plant", "houseplant"),
    "lamp": ("lamp", "light"),
    "bookshelf": ("bookshelf", "bookcase", "shelf"),
    "bed": ("bed",),
    "nightstand": ("nightstand", "bedside table"),
    "wardrobe": ("wardrobe", "closet"),
    "dresser": ("dresser", "chest of drawers"),
    "desk": ("desk", "writing desk"),
    "fridge": ("fridge", "refrigerator"),
    "stove": ("stove", "oven", "cooker"),
    "counter": ("counter", "kitchen counter", "countertop"),
    "cabinet": ("cabinet", "cupboard"),
    "toilet": ("toilet",),
    "sink": ("sink", "basin"),
    "bathtub": ("bathtub", "tub", "bath"),
    "washing machine": ("washing machine", "washer"),
    "bench": ("bench",),
    "coat rack": ("coat rack", "coat stand"),
    "fireplace": ("fireplace",),
    "aquarium": ("aquarium", "fish tank"),
    "clock": ("clock", "grandfather clock"),
    "piano": ("piano",),
    "toy chest": ("toy chest", "toy box"),
    "laundry basket": ("laundry basket", "hamper"),
    "painting": ("painting", "picture", "artwork"),
    "television": ("television", "tv", "flat screen"),
    "rug": ("rug", "carpet", "mat"),
    "chair": ("chair",),
    "shower": ("shower", "shower cabin"),
    "dryer": ("dryer", "tumble dryer"),
    "dishwasher": ("dishwasher",),
    "filing cabinet": ("filing cabinet", "file cabinet"),
    "shoe rack": ("shoe rack", "shoe shelf"),
    "beanbag": ("beanbag", "bean bag"),
    "sideboard": ("sideboard", "buffet"),
    "umbrella stand": ("umbrella stand",),
}
SIZE_WORDS: dict[str, tuple[str, ...]] = {
    "tall": ("tall", "large", "big"),
    "small": ("small", "little"),
    "low": ("low", "short"),
    "": ("",),
}
COLOR_WORDS: dict[str, tuple[str, ...]] = {
    "grey": ("grey", "gray"),
    "teal": ("teal", "turquoise"),
    "purple": ("purple", "violet"),
}
ROOM_SIZE_WORDS = {
    "big": ("big", "large", "spacious", "roomy"),
    "small": ("small", "little", "tiny", "compact"),
    "long": ("long", "narrow", "thin"),
}
NUMBER_WORDS = (
    "zero",
    "one",
    "two",
    "three",
    "four",
    "five",
    "six",
    "seven",
    "eight",
    "nine",
    "ten",
    "eleven",
    "twelve",
    "thirteen",
    "fourteen",
    "fifteen",
)

_GO = (
    "walk",
    "go",
    "head",
    "move",
    "proceed",
    "continue",
    "make your way",
    "carry on",
    "keep going",
    "travel",
    "stroll",
)
_EXIT = (
    "exit the {r}",
    "leave the {r}",
    "walk out of the {r}",
    "go out of the {r}",
    "step out of the {r}",
    "head out of the {r}",
    "get out of the {r}",
    "depart from the {r}",
    "make your way out of the {r}",
)
_ENTER = (
    "enter the {r}",
    "go into the {r}",
    "walk into the {r}",
    "step into the {r}",
    "head into the {r}",
    "make your way into the {r}",
    "move into the {r}",
    "proceed into the {r}",
    "continue into the {r}",
    "arrive in the {r}",
    "find your way into the {r}",
)
_DOOR = (
    "go through the {door} {side} into the {r}",
    "walk through the {door} {side} to the {r}",
    "pass through the {door} {side} into the {r}",
    "take the {door} {side} into the {r}",
    "use the {door} {side} to get to the {r}",
)
_DOOR_NOUN = ("doorway", "door", "opening", "entrance", "archway", "passage", "doorframe")
_DOOR_SIDE = {
    "left": ("on your left", "on the left", "to your left", "to the left"),
    "right": ("on your right", "on the right", "to your right", "to the right"),
    "ahead": ("ahead of you", "in front of you", "straight ahead", "directly ahead"),
}
_TURN = (
    "turn {d}",
    "make a {d}",
    "take a {d}",
    "go {d}",
    "turn to your {d}",
    "make a {d} turn",
    "take a {d} turn",
    "hang a {d}",
    "swing {d}",
    "rotate {d}",
    "pivot {d}",
    "turn towards your {d}",
)
_SLIGHT = ("bear {d}", "veer {d}", "turn slightly {d}", "curve {d}", "turn a little to the {d}", "drift {d}")
_AROUND = (
    "turn around",
    "turn back",
    "face the opposite direction",
    "spin around",
    "do a u-turn",
    "turn so you face the other way",
    "turn all the way around",
    "reverse direction",
)
_STRAIGHT = (
    "go straight",
    "walk forward",
    "head straight ahead",
    "move forward",
    "walk straight ahead",
    "go ahead",
    "keep straight",
    "proceed forward",
)
_DISTANCE = (
    "walk {how} {n} {unit}",
    "go forward {how} {n} {unit}",
    "continue straight for {how} {n} {unit}",
    "move ahead {how} {n} {unit}",
    "keep walking for {how} {n} {unit}",
)
_HOW = ("about", "roughly", "around", "approximately", "nearly", "almost")
_UNIT = ("metres", "meters")
_PASS = (
    "walk past the {o}",
    "go past the {o}",
    "pass the {o}",
    "walk by the {o}",
    "pass by the {o}",
    "continue past the {o}",
    "move past the {o}",
    "walk alongside the {o}",
    "go by the {o}",
    "stroll past the {o}",
    "skirt the {o}",
)
_CROSS = ("walk across the {o}", "cross the {o}", "step over the {o}", "go over the {o}", "walk over the {o}")
_SIDE = (
    "on your {d}",
    "on the {d}",
    "to your {d}",
    "keeping it on your {d}",
    "which will be on your {d}",
    "with it on your {d}",
)
_TOWARD = (
    "head towards the {o}",
    "walk towards the {o}",
    "go toward the {o}",
    "walk in the direction of the {o}",
    "approach the {o}",
    "make your way over to the {o}",
)
_STOP = (
    "stop next to the {o}",
    "stop beside the {o}",
    "wait by the {o}",
    "stop near the {o}",
    "stop in front of the {o}",
    "come to a stop at the {o}",
    "halt next to the {o}",
    "finish at the {o}",
    "end next to the {o}",
    "wait next to the {o}",
    "stop right by the {o}",
    "stand in front of the {o}",
    "stop close to the {o}",
    "stay by the {o}",
    "pause beside the {o}",
    "remain next to the {o}",
    "come to rest by the {o}",
    "position yourself in front of the {o}",
)
_STOP_SENT = (
    "your destination is the {o}{where}, stop there",
    "the goal is the {o}{where}; wait there",
    "you are done when you reach the {o}{where}",
    "stop once you get to the {o}{where}",
    "your final spot is beside the {o}{where}",
    "you have arrived when you are at the {o}{where}",
)
_NEIGHBOUR = ("next to the {o}", "beside the {o}", "near the {o}", "by the {o}", "close to the {o}")
_GOAL_SIDE = (
    "it will be on your {d}",
    "you will see it on your {d}",
    "it should be to your {d}",
    "look for it on your {d}",
)
_THEN = ("then", "and then", "after that", "next", "now", "from there", "afterwards")
_START = ("you are in the {r}", "you start in the {r}", "you begin in the {r}", "you are standing in the {r}")
_START_NEAR = (
    "you are standing {rel} the {o} in the {r}",
    "you start {rel} the {o} in the {r}",
    "you begin {rel} the {o} in the {r}",
)
_START_REL = ("next to", "beside", "near", "by", "close to")
_START_FACING = {
    "ahead": ("facing the {o}", "looking at the {o}", "with the {o} in front of you"),
    "behind": ("with the {o} behind you", "with your back to the {o}"),
    "left": ("with the {o} on your left", "with the {o} to your left"),
    "right": ("with the {o} on your right", "with the {o} to your right"),
}
_THROUGH = (
    "walk through the {r}",
    "cross the {r}",
    "go across the {r}",
    "pass through the {r}",
    "continue through the {r}",
    "head across the {r}",
)
_SHORT = (
    "walk a few {unit}",
    "go a short distance",
    "continue a little further",
    "walk a couple of {unit}",
    "move a bit further ahead",
    "keep going a short way",
)
_PLACEMENT = {
    "wall": ("against the wall", "along the wall", "by the wall"),
    "corner": ("in the corner", "in the corner of the room", "tucked in the corner"),
    "middle": ("in the middle of the room", "in the centre of the room", "in the center of the room"),
}
_TAIL = (
    "and you are done",
    "that is your destination",
    "and wait there",
    "and you have reached your goal",
    "that is where you finish",
    "this is the end of the route",
)
_ADVERB = ("slowly", "carefully", "steadily", "quietly")
_OPEN = ("okay", "alright", "please", "hello", "hi", "ok", "so")
_JOIN = (
    ", then ",
    " and ",
    ", ",
    " and then ",
    ", after that ",
    ", next ",
    " before you ",
    ", and once there ",
    ", afterwards ",
)


@dataclass
class Route:
    """What an instruction can say about a path, in order of arc length along it."""

    start_room: int
    goal_room: int
    initial_turn: float  # signed degrees to face the first leg (+ = left)
    # (s, kind, payload): ("enter", (room, door side)) ("turn", deg) ("pass", (obj, side)) ("cross", obj)
    # ("straight", metres)
    events: list[tuple[float, str, Any]]
    goal: Object
    length: float
    start_near: Object | None = None
    goal_neighbour: Object | None = None
    goal_side: str = ""  # where the goal object is when the path ends: left | right | ahead
    room_sizes: dict[int, str] = field(default_factory=dict)
    start_near_side: str = ""  # where start_near is as the agent starts: ahead | behind | left | right
    goal_placement: str = ""  # wall | corner | middle: where the goal object stands in its room
    through: set[int] = field(default_factory=set)  # rooms entered and left again (walked through)


def tokenize(text: str) -> list[str]:
    return re.findall(r"[a-z]+(?:-[a-z]+)?|[.,;]", text.lower())


def analyse(
    house: House, path: np.ndarray, start_heading: float, goal: Object, pass_radius: float = 0.9
) -> Route:
    """Rooms entered, turns made and objects passed along ``path`` (dense, ~0.25 m apart)."""
    path = np.asarray(path, dtype=np.float64)
    xz = path[:, [0, 2]]
    seg = np.linalg.norm(np.diff(xz, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    rooms = house.room_at(path)
    events: list[tuple[float, str, Any]] = []
    for room, first in _room_entries(rooms, s):
        events.append((float(s[first]), "enter", (room, _door_side(xz, s, first))))
    keep = simplify(xz, 0.3)
    corners = xz[keep]
    for k in range(1, len(corners) - 1):
        a, b = corners[k] - corners[k - 1], corners[k + 1] - corners[k]
        if np.linalg.norm(a) < 0.5 or np.linalg.norm(b) < 0.5:
            continue
        ang = signed_angle(a, b)
        if abs(ang) >= 40:
            events.append((float(s[keep[k]]), "turn", ang))
    start_near = _nearest(house, xz[0], int(rooms[0]), 1.3, exclude=goal.id)
    for o in house.objects:
        if o.id == goal.id or (start_near is not None and o.id == start_near.id):
            continue  # the goal is for the last sentence, the object by the start for the first
        d = o.footprint_distance(xz[:, 0], xz[:, 1])
        i = int(np.argmin(d))
        if o.hi[1] < 0.1:  # a rug: walked over, not past
            if d[i] == 0 and s[i] > 0.5 and s[-1] - s[i] > 1.0:
                events.append((float(s[i]), "cross", o))
            continue
        if d[i] > pass_radius or s[i] < 0.5 or s[-1] - s[i] < 1.0:
            continue
        events.append((float(s[i]), "pass", (o, _side(xz, i, _center(o)))))
    # long stretches with nothing to say about them get a distance
    marks = sorted([0.0, float(s[-1])] + [e[0] for e in events])
    for a, b in zip(marks[:-1], marks[1:], strict=True):
        if b - a >= 3.0:
            events.append((a + 0.01, "straight", b - a))
    events.sort(key=lambda e: e[0])
    ahead = int(np.searchsorted(s, min(1.0, s[-1])))
    first_leg = xz[max(ahead, 1)] - xz[0]
    forward = np.array([-math.sin(start_heading), -math.cos(start_heading)])
    near_side = ""
    if start_near is not None:
        ang = signed_angle(forward, _center(start_near) - xz[0])
        near_side = (
            "ahead" if abs(ang) < 45 else "behind" if abs(ang) > 135 else "left" if ang > 0 else "right"
        )
    entered = [e[2][0] for e in events if e[1] == "enter"]
    neighbour = _nearest(house, _center(goal), goal.room, 1.2, exclude=goal.id, footprint_of=goal)
    end_dir = xz[-1] - xz[max(0, len(xz) - 3)]
    goal_side = ""
    if np.linalg.norm(end_dir) > 1e-6:
        ang = signed_angle(end_dir, _center(goal) - xz[-1])
        goal_side = "ahead" if abs(ang) < 30 else ("left" if ang > 0 else "right")
    return Route(
        int(rooms[0]),
        int(rooms[-1]),
        signed_angle(forward, first_leg),
        events,
        goal,
        float(s[-1]),
        start_near,
        neighbour,
        goal_side,
        _room_sizes(house),
        near_side,
        _placement(house, goal),
        set(entered[:-1]),
    )


def _placement(house: House, o: Object) -> str:
    """Whether an object stands against one wall, in a corner, or free in the room."""
    r = house.rooms[o.room]
    gaps = (o.lo[0] - r.lo[0], r.hi[0] - o.hi[0], o.lo[2] - r.lo[1], r.hi[1] - o.hi[2])
    touching = sum(g < 0.2 for g in gaps)
    return "corner" if touching >= 2 else "wall" if touching == 1 else "middle"


def _room_entries(rooms: np.ndarray, s: np.ndarray) -> list[tuple[int, int]]:
    """(room, first index) of each room entered, ignoring brief clips of a corner at a doorway."""
    runs: list[tuple[int, int, int]] = []  # (room, first index, last index)
    for i, r in enumerate(rooms):
        if runs and runs[-1][0] == r:
            runs[-1] = (int(r), runs[-1][1], i)
        else:
            runs.append((int(r), i, i))
    runs = [run for k, run in enumerate(runs) if k in (0, len(runs) - 1) or s[run[2]] - s[run[1]] >= 0.6]
    merged: list[tuple[int, int, int]] = []
    for run in runs:
        if merged and merged[-1][0] == run[0]:
            merged[-1] = (run[0], merged[-1][1], run[2])
        else:
            merged.append(run)
    return [(room, first) for room, first, _ in merged[1:]]


def _door_side(xz: np.ndarray, s: np.ndarray, i: int) -> str:
    """Where the doorway at index ``i`` is as seen from 1.5 m before it, along the path."""
    j = int(np.searchsorted(s, max(0.0, s[i] - 1.5)))
    k = int(np.searchsorted(s, max(0.0, s[i] - 2.0)))
    heading = xz[j] - xz[k] if j > k else xz[min(j + 1, len(xz) - 1)] - xz[j]
    if np.linalg.norm(heading) < 1e-6:
        return "ahead"
    ang = signed_angle(heading, xz[i] - xz[j])
    return "ahead" if abs(ang) < 35 else ("left" if ang > 0 else "right")


def _center(o: Object) -> np.ndarray:
    return np.array([(o.lo[0] + o.hi[0]) / 2, (o.lo[2] + o.hi[2]) / 2])


def _side(xz: np.ndarray, i: int, point: np.ndarray) -> str:
    j = min(i + 1, len(xz) - 1)
    t = xz[j] - xz[max(j - 1, 0)]
    return "left" if signed_angle(t, point - xz[i]) > 0 else "right"


def _nearest(
    house: House,
    point: np.ndarray,
    room: int,
    radius: float,
    *,
    exclude: int,
    footprint_of: Object | None = None,
) -> Object | None:
    """The closest describable object of ``room`` within ``radius`` of a point (or of an object)."""
    best, best_d = None, radius
    for o in house.objects:
        if o.id == exclude or o.room != room or not house.describable(o):
            continue
        if footprint_of is not None:
            c = _center(footprint_of)
            half = (
                np.array([footprint_of.hi[0] - footprint_of.lo[0], footprint_of.hi[2] - footprint_of.lo[2]])
                / 2
            )
            d = float(o.footprint_distance(np.array([c[0]]), np.array([c[1]]))[0]) - float(half.min())
        else:
            d = float(o.footprint_distance(np.array([point[0]]), np.array([point[1]]))[0])
        if d < best_d:
            best, best_d = o, d
    return best


def _room_sizes(house: House) -> dict[int, str]:
    """ "small" / "big" for the extremes of a house's rooms, "long" for a hallway."""
    areas = {r.id: (r.hi[0] - r.lo[0]) * (r.hi[1] - r.lo[1]) for r in house.rooms if r.type != "hallway"}
    out = {r.id: "long" for r in house.rooms if r.type == "hallway"}
    if len(areas) >= 3:
        out[min(areas, key=areas.__getitem__)] = "small"
        out[max(areas, key=areas.__getitem__)] = "big"
    return out


def signed_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Degrees from direction ``a`` to ``b`` in the x-z plane, positive = a left turn (about +y)."""
    cross = a[0] * b[1] - a[1] * b[0]
    return math.degrees(math.atan2(-cross, float(np.dot(a, b))))


class Phraser:
    """Turns a ``Route`` into instructions; ``rng`` picks words and details, nothing else."""

    def __init__(self, house: House, rng: np.random.Generator) -> None:
        self.house, self.rng = house, rng

    def pick(self, options: tuple[str, ...] | list[str]) -> str:
        return str(options[int(self.rng.integers(len(options)))])

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def room(self, room_id: int, sizes: dict[int, str] | None = None) -> str:
        name = self.pick(ROOM_WORDS[self.house.rooms[room_id].type])
        if sizes and room_id in sizes and self.chance(0.3):
            return f"{self.pick(ROOM_SIZE_WORDS[sizes[room_id]])} {name}"
        return name

    def obj(self, o: Object) -> str:
        size = self.pick(SIZE_WORDS[o.size])
        color = self.pick(COLOR_WORDS.get(o.color, (o.color,)))
        return " ".join(w for w in (size, color, self.pick(NOUN_WORDS[o.category])) if w)

    def turn(self, deg: float) -> str:
        d = "left" if deg > 0 else "right"
        if abs(deg) >= 135:
            return self.pick(_AROUND)
        if abs(deg) < 60:
            return self.pick(_SLIGHT).format(d=d)
        return self.pick(_TURN).format(d=d)

    def distance(self, metres: float) -> str:
        n = max(1, min(len(NUMBER_WORDS) - 1, int(round(metres))))
        if n <= 3 and self.chance(0.5):
            return self.pick(_SHORT).format(unit=self.pick(_UNIT))
        text = self.pick(_DISTANCE).format(how=self.pick(_HOW), n=NUMBER_WORDS[n], unit=self.pick(_UNIT))
        return f"{text} {self.pick(_ADVERB)}" if self.chance(0.1) else text

    def instruction(self, route: Route, detail: int) -> str:
        """One phrasing; ``detail`` 0 (terse) .. 2 (every turn, distances, several landmarks)."""
        sizes = route.room_sizes
        clauses: list[str] = []
        start = route.start_room
        opening = ""
        if detail >= 1 and self.chance(0.45):
            if route.start_near is not None and self.chance(0.6):
                if route.start_near_side and self.chance(0.4):
                    opening = (
                        self.pick(_START).format(r=self.room(start, sizes))
                        + " "
                        + self.pick(_START_FACING[route.start_near_side]).format(o=self.obj(route.start_near))
                    )
                else:
                    opening = self.pick(_START_NEAR).format(
                        rel=self.pick(_START_REL), o=self.obj(route.start_near), r=self.room(start, sizes)
                    )
            else:
                opening = self.pick(_START).format(r=self.room(start, sizes))
        first = ""
        if abs(route.initial_turn) >= 45:
            first = self.turn(route.initial_turn)
        elif detail > 0 and self.chance(0.5):
            first = self.pick(_STRAIGHT)
        if first:
            clauses.append(first)
        max_pass = (0, 1, 3)[detail]
        passes = 0
        left_start = False
        for _, kind, payload in route.events:
            if kind == "enter":
                room, side = payload
                if detail >= 1 and self.chance(0.35):
                    text = self.pick(_DOOR).format(
                        door=self.pick(_DOOR_NOUN), side=self.pick(_DOOR_SIDE[side]), r=self.room(room, sizes)
                    )
                elif room in route.through and detail >= 1 and self.chance(0.4):
                    text = self.pick(_THROUGH).format(r=self.room(room, sizes))
                else:
                    text = self.pick(_ENTER).format(r=self.room(room, sizes))
                if not left_start:  # the first doorway is where the start room is left
                    left_start = True
                    text = f"{self.pick(_EXIT).format(r=self.room(start, sizes))} and {text}"
                    if clauses and clauses[-1] == first and self.chance(0.6):
                        text = f"{clauses.pop()} and {text}"
                clauses.append(text)
            elif kind == "turn" and detail >= 1:
                clauses.append(self.turn(float(payload)))
            elif kind == "straight" and detail >= 1 and self.chance(0.2 + 0.3 * detail):
                clauses.append(self.distance(float(payload)))
            elif kind == "cross" and passes < max_pass and self.house.describable(payload):
                passes += 1
                clauses.append(self.pick(_CROSS).format(o=self.obj(payload)))
            elif kind == "pass" and passes < max_pass:
                o, side = payload
                if not self.house.describable(o):
                    continue
                passes += 1
                text = self.pick(_PASS).format(o=self.obj(o))
                if self.chance(0.6):
                    text += " " + self.pick(_SIDE).format(d=side)
                clauses.append(text)
        if detail >= 2 and self.chance(0.35):
            clauses.append(self.pick(_TOWARD).format(o=self.obj(route.goal)))
        clauses = _dedupe(clauses)
        return self._sentences(opening, clauses, self._stop(route, detail), detail)

    def _stop(self, route: Route, detail: int) -> str:
        goal = self.obj(route.goal)
        if route.goal_neighbour is not None and self.chance(0.15 + 0.15 * detail):
            goal += " " + self.pick(_NEIGHBOUR).format(o=self.obj(route.goal_neighbour))
        where = f" in the {self.room(route.goal_room, route.room_sizes)}"
        if self.chance(0.25):
            stop = self.pick(_STOP_SENT).format(o=goal, where=where)
        else:
            stop = self.pick(_STOP).format(o=goal) + where
        if route.goal_side in ("left", "right") and detail >= 1 and self.chance(0.25):
            stop += "; " + self.pick(_GOAL_SIDE).format(d=route.goal_side)
        elif route.goal_placement and detail >= 1 and self.chance(0.25):
            stop += "; it is " + self.pick(_PLACEMENT[route.goal_placement])
        elif self.chance(0.15):
            stop += ", " + self.pick(_TAIL)
        return stop

    def _sentences(self, opening: str, clauses: list[str], stop: str, detail: int) -> str:
        """The opening sentence (if any), the clauses grouped into sentences, the stop: 2-5 in all."""
        if not clauses:
            clauses = [self.pick(_GO) + " " + self.pick(("ahead", "forward", "on"))]
        target = min(len(clauses), 1 + detail + int(self.rng.integers(0, 2)), 3 if opening else 4)
        groups: list[list[str]] = [[] for _ in range(target)]
        for k, c in enumerate(clauses):
            groups[k * target // len(clauses)].append(c)
        sentences = []
        for g in groups:
            text = g[0]
            for c in g[1:]:
                text += self.pick(_JOIN) + c
            sentences.append(text)
        opener = self.pick(_OPEN) if self.chance(0.15) else ""
        if opener:
            sentences[0] = f"{opener}, {sentences[0]}" if opener != "please" else f"please {sentences[0]}"
        if opening:
            sentences.insert(0, opening)
        if len(sentences) >= 2 and self.chance(0.3):
            sentences[-1] += ", " + self.pick(_THEN) + " " + stop
        else:
            sentences.append(stop)
        return " ".join(_capitalise(x) + "." for x in sentences)


def _dedupe(clauses: list[str]) -> list[str]:
    out: list[str] = []
    for c in clauses:
        if not out or out[-1] != c:
            out.append(c)
    return out


def _capitalise(text: str) -> str:
    text = text.strip()
    return text[:1].upper() + text[1:]


def instructions(
    house: House, path: np.ndarray, start_heading: float, goal: Object, n: int, rng: np.random.Generator
) -> list[str]:
    """``n`` distinct phrasings of one path (detail cycles terse -> detailed)."""
    route = analyse(house, path, start_heading, goal)
    phraser = Phraser(house, rng)
    out: list[str] = []
    for _ in range(n * 4):
        text = phraser.instruction(route, detail=(len(out) + 1) % 3 if n > 1 else 2)
        if text not in out:
            out.append(text)
        if len(out) == n:
            break
    while len(out) < n:  # only if every draw collided, which tiny routes can do
        out.append(out[-1])
    return out
