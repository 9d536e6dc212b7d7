"""Procedural houses: deterministic, tiled by rooms joined by doorways, furnished, exported faithfully."""

from __future__ import annotations

import json

import networkx as nx
import numpy as np
import pytest

from vln.errors import UserError
from vln.plugins.envs.rooms.house import (
    COLORS,
    FURNISHING,
    KINDS,
    House,
    HouseSpec,
    generate_house,
    load_sidecar,
)


def test_same_seed_same_files_and_different_seed_different_house(tmp_path):
    a, b = tmp_path / "a.glb", tmp_path / "b.glb"
    generate_house(7).save(a)
    generate_house(7).save(b)
    assert a.read_bytes() == b.read_bytes()
    assert a.with_suffix(".boxes.json").read_bytes() == b.with_suffix(".boxes.json").read_bytes()
    assert generate_house(7).sidecar() != generate_house(8).sidecar()


@pytest.mark.parametrize("seed", range(3))
def test_rooms_tile_the_plan_and_doors_connect_them(seed):
    house = generate_house(seed)
    (x0, z0), (x1, z1) = house.bounds
    area = sum((r.hi[0] - r.lo[0]) * (r.hi[1] - r.lo[1]) for r in house.rooms)
    assert area == pytest.approx((x1 - x0) * (z1 - z0), rel=1e-6)  # no gaps, no overlaps (rectangles)
    named = [r for r in house.rooms if r.type != "hallway"]
    assert HouseSpec().min_rooms <= len(named) <= HouseSpec().max_rooms
    assert len({r.type for r in named}) == len(named)  # "the kitchen" is unambiguous
    graph = nx.Graph()
    graph.add_nodes_from(r.id for r in house.rooms)
    for d in house.doors:
        a, b = (house.rooms[i] for i in d.rooms)
        # the doorway lies on the wall the two rooms share, and is wide enough to walk through
        for r in (a, b):
            on_wall = d.line in ((r.lo[1], r.hi[1]) if d.axis == "x" else (r.lo[0], r.hi[0]))
            span = (r.lo[0], r.hi[0]) if d.axis == "x" else (r.lo[1], r.hi[1])
            assert on_wall and span[0] <= d.lo < d.hi <= span[1]
        assert d.hi - d.lo >= 0.9
        graph.add_edge(*d.rooms)
    assert nx.is_connected(graph)


@pytest.mark.parametrize("seed", range(3))
def test_objects_are_named_coloured_and_inside_their_room(seed):
    house = generate_house(seed)
    assert len(house.objects) >= 3 * len(house.rooms) - 2
    for o in house.objects:
        room = house.rooms[o.room]
        assert room.lo[0] <= o.lo[0] < o.hi[0] <= room.hi[0]
        assert room.lo[1] <= o.lo[2] < o.hi[2] <= room.hi[1]
        assert o.color in COLORS
        assert o.phrase.endswith(o.category) and o.color in o.phrase
        boxes = [b for b in house.boxes if b.object == o.id]
        assert boxes and any(b.color == COLORS[o.color] for b in boxes)  # the named colour is visible


def test_rooms_have_their_defining_furniture():
    """A kitchen has a fridge, a bedroom a bed...; only a very tight room may go without."""
    rooms = missing = 0
    for seed in range(25):
        house = generate_house(seed)
        for room in house.rooms:
            required, _ = FURNISHING[room.type]
            present = {f"{o.size} {o.category}".strip() for o in house.objects if o.room == room.id}
            rooms += 1
            missing += not set(required) <= present
    assert missing <= 0.03 * rooms


def test_sizes_named_in_phrases_are_true():
    tall = [o.hi[1] for s in range(5) for o in generate_house(s).objects if o.size == "tall"]
    small = [o.hi[1] for s in range(5) for o in generate_house(s).objects if o.size in ("small", "low")]
    assert min(tall) > 1.5 and max(small) < 1.0


def test_sidecar_matches_the_glb_and_the_sim_reads_both(tmp_path):
    from vln.plugins.envs.vlnce.mesh import load_mesh
    from vln.plugins.envs.vlnce.renderer import Boxes

    house = generate_house(3)
    glb = tmp_path / "h.glb"
    house.save(glb)
    side = load_sidecar(glb)
    assert side["format"] == "vln-boxes" and side["up_axis"] == "y"
    boxes = Boxes.load(glb.with_suffix(".boxes.json"))
    mesh = load_mesh(glb, up_axis="y")
    assert len(mesh.faces) == 12 * len(boxes.lo)
    np.testing.assert_allclose(mesh.bounds, [boxes.lo.min(0), boxes.hi.max(0)], atol=1e-4)
    assert {tuple(c) for c in mesh.face_colors} == {tuple(c) for c in boxes.colors}
    assert mesh.bounds[0][1] < 0 < 2.4 < mesh.bounds[1][1]  # floor below y = 0, ceiling above: y-up
    # the sidecar's rooms and objects are the house's
    assert [r["type"] for r in side["rooms"]] == [r.type for r in house.rooms]
    assert [o["phrase"] for o in side["objects"]] == [o.phrase for o in house.objects]
    assert House.from_sidecar(side) == house  # read back, it is the house that was generated


def test_bad_sidecar_is_a_user_error(tmp_path):
    glb = tmp_path / "h.glb"
    with pytest.raises(UserError, match="missing"):
        load_sidecar(glb)
    glb.with_suffix(".boxes.json").write_text("{not json")
    with pytest.raises(UserError, match="malformed"):
        load_sidecar(glb)


@pytest.mark.parametrize("seed", range(2))
def test_every_room_is_navigable_and_reachable(seed):
    from vln.plugins.envs.vlnce.navgrid import NavGrid

    house = generate_house(seed)
    grid = NavGrid.from_mesh(house.to_scene(), agent_radius=0.1)
    rooms = house.room_at(grid.positions)
    centres = []
    for r in house.rooms:
        mine = grid.positions[rooms == r.id]
        assert len(mine) * grid.cell_size**2 > 0.3 * (r.hi[0] - r.lo[0]) * (r.hi[1] - r.lo[1]), r.type
        centres.append(mine[len(mine) // 2])
    d = grid.geodesic_distances(np.array(centres), centres[0])
    assert np.isfinite(d).all()


def test_house_spec_is_checked():
    with pytest.raises(UserError, match="house size"):
        generate_house(0, HouseSpec(min_rooms=5, max_rooms=4))


def test_furniture_catalogue_is_consistent():
    for room, (required, optional) in FURNISHING.items():
        for key in required + optional:
            assert key in KINDS, (room, key)
    # every colour an object may take is a named one
    assert {c for k in KINDS.values() for c in k.colors} <= set(COLORS)
    json.dumps(generate_house(0).sidecar())  # serialisable as is
