"""Generated instructions: 2-5 sentences, name the goal and its room, mention only what is near the path."""

from __future__ import annotations

import math
import re
from functools import lru_cache

import numpy as np
import pytest

from vln.plugins.envs.rooms import language
from vln.plugins.envs.rooms.house import House, Object, Room, generate_house
from vln.plugins.envs.rooms.language import (
    COLOR_WORDS,
    NOUN_WORDS,
    ROOM_SIZE_WORDS,
    ROOM_WORDS,
    SIZE_WORDS,
    analyse,
    instructions,
    tokenize,
)


@lru_cache(maxsize=1)
def _routes() -> list[tuple[House, object, list[str]]]:
    """Paths of two houses with three phrasings each, as the generator makes them."""
    from vln.plugins.envs.rooms.sampling import PathSpec, sample_paths
    from vln.plugins.envs.vlnce.navgrid import NavGrid
    from vln.plugins.envs.vlnce.simulator import Simulator

    out = []
    for seed in (11, 12):
        house = generate_house(seed)
        scene = house.to_scene()
        grid = NavGrid.from_mesh(scene, agent_radius=0.1)
        planner = NavGrid.from_mesh(scene, cell_size=0.1, agent_radius=0.3)
        sim = Simulator(_SceneStub(grid))
        for k, p in enumerate(sample_paths(house, sim, planner, np.random.default_rng(seed), 9, PathSpec())):
            texts = instructions(house, p.locations, p.heading, p.goal, 3, np.random.default_rng([seed, k]))
            out.append((house, p, texts))
    return out


class _SceneStub:
    """The parts of a simulator scene the expert uses (it never renders)."""

    def __init__(self, grid: object) -> None:
        self.navgrid = grid


def _surface_forms(o: Object) -> set[str]:
    return {
        " ".join(w for w in (s, c, n) if w)
        for s in SIZE_WORDS[o.size]
        for c in COLOR_WORDS.get(o.color, (o.color,))
        for n in NOUN_WORDS[o.category]
    }


def _room_forms(room_type: str) -> set[str]:
    base = set(ROOM_WORDS[room_type])
    return base | {f"{a} {b}" for sizes in ROOM_SIZE_WORDS.values() for a in sizes for b in base}


def _mentions(text: str, forms: set[str]) -> bool:
    return any(re.search(rf"\b{re.escape(f)}\b", text.lower()) for f in forms)


def test_two_to_five_sentences_naming_the_goal_and_its_room():
    routes = _routes()
    assert len(routes) >= 12
    for house, p, texts in routes:
        assert len(texts) == 3 and len(set(texts)) == 3
        for text in texts:
            sentences = [s for s in re.split(r"(?<=\.)\s+", text.strip()) if s]
            assert 2 <= len(sentences) <= 5, text
            assert all(s[0].isupper() and s.endswith(".") for s in sentences), text
            assert _mentions(text, _surface_forms(p.goal)), (p.goal.phrase, text)
            assert _mentions(text, _room_forms(house.rooms[p.goal.room].type)), text
            assert house.describable(p.goal)  # "the <goal> in the <room>" is unambiguous


def test_objects_mentioned_are_the_goal_its_neighbour_the_start_or_near_the_path():
    for house, p, texts in _routes():
        route = analyse(house, p.locations, p.heading, p.goal)
        allowed = {p.goal.id}
        allowed |= {o.id for o in (route.goal_neighbour, route.start_near) if o is not None}
        xz = p.locations[:, [0, 2]]
        for text in texts:
            for o in house.objects:
                if o.id in allowed or not _mentions(text, _surface_forms(o)):
                    continue
                # another object with the same surface form may be the one meant
                twins = [q for q in house.objects if _surface_forms(q) & _surface_forms(o)]
                near = [q for q in twins if q.footprint_distance(xz[:, 0], xz[:, 1]).min() <= 0.9]
                assert near or any(q.id in allowed for q in twins), (o.phrase, text)


def test_turn_directions_follow_the_heading_convention():
    """Heading 0 faces -z; TURN_LEFT is +; a path bending towards -x from -z is a left turn."""
    room = Room(0, "kitchen", (-10.0, -10.0), (10.0, 10.0))
    goal = Object(0, "lamp", "red", "tall", 0, (-4.0, 0.0, -4.5), (-3.6, 1.7, -4.1), (1.0, 0.0))
    house = House(0, 2.6, [room], [], [goal])
    leg1 = np.stack([np.zeros(13), np.zeros(13), -np.linspace(0, 3, 13)], axis=1)
    leg2 = np.stack([-np.linspace(0.25, 3, 12), np.zeros(12), np.full(12, -3.0)], axis=1)
    path = np.vstack([leg1, leg2])
    route = analyse(house, path, 0.0, goal)
    turns = [e[2] for e in route.events if e[1] == "turn"]
    assert abs(route.initial_turn) < 10 and len(turns) == 1 and turns[0] == pytest.approx(90, abs=10)
    assert analyse(house, path, math.pi / 2, goal).initial_turn == pytest.approx(-90, abs=10)  # facing -x
    assert analyse(house, path, math.pi, goal).initial_turn == pytest.approx(180, abs=10) or analyse(
        house, path, math.pi, goal
    ).initial_turn == pytest.approx(-180, abs=10)
    text = " ".join(
        language.Phraser(house, np.random.default_rng(0)).instruction(route, 2) for _ in range(20)
    )
    assert "left" in text and "right" not in text


def test_same_rng_same_words_and_a_vocabulary_of_hundreds():
    house, p, texts = _routes()[0]
    again = instructions(house, p.locations, p.heading, p.goal, 3, np.random.default_rng([11, 0]))
    assert again == texts
    tables = [ROOM_WORDS, NOUN_WORDS, SIZE_WORDS, COLOR_WORDS, ROOM_SIZE_WORDS]
    words = {w for t in tables for forms in t.values() for f in forms for w in tokenize(f)}
    templates = [v for k, v in vars(language).items() if k.startswith("_") and isinstance(v, tuple)]
    words |= {
        w for t in templates for f in t if isinstance(f, str) for w in tokenize(re.sub(r"\{\w+\}", "", f))
    }
    words |= set(language.NUMBER_WORDS)
    assert len(words) >= 300
    used = {w for _, _, ts in _routes() for t in ts for w in tokenize(t) if w.isalpha()}
    assert len(used) >= 150  # a couple of dozen paths already use most of them
