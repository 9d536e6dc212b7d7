"""``RoomLabels``: which room type each part of the RGB frame shows, as extra observations.

The training split's environments carry them so that a policy can learn to see room types (the
CMA policy's ``room_head``), which is what the instructions' last words name: "... stop by the
red lamp in the kitchen". Evaluation splits never carry them. They are what a semantic camera
gives: the box renderer says which box each pixel shows, and every box of a generated house
belongs to one room. Five keys are added:

- ``room_types`` (grid, grid, len(ROOM_TYPES) + 1): per cell of a grid over the frame, the share
  of its pixels showing each room type, the last class for the ceiling and what shows no box;
- ``goal_type`` (): the ``ROOM_TYPES`` index of the room the goal stands in;
- ``next_type`` (): the type of the next room the shortest path to the goal enters after the one
  the agent stands in, the goal room's own once the agent is in it. It is the step of the route
  the words describe next ("... go through the hallway into the kitchen"), read off the map as
  the expert's actions are: a policy that reads it off the words follows the route instead of
  searching for the goal's room;
- ``first_turn`` (): which way the route's first leg lies from the start's heading, 0 ahead
  (within 45°), 1 left, 2 right, 3 behind (135° or more): what the instruction's first words say
  ("turn back", "make a left", ...; ``language.Phraser.turn``). It is the episode's, the same at
  every step.
- ``goal_object`` (grid, grid): per cell, the share of its pixels showing the goal's object, the one
  the instruction's last words describe ("... the white basin beside the blue toilet"). Its size in
  the frame says how near the goal is: the room's label is the same at its doorway and at the goal.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from vln.errors import UserError
from vln.plugins.envs.rooms.house import ROOM_TYPES, House, load_sidecar
from vln.plugins.envs.rooms.language import signed_angle
from vln.plugins.envs.rooms.sampling import goal_object
from vln.plugins.envs.vlnce.simulator import forward_vector, heading_from_quaternion

NUM_CLASSES = len(ROOM_TYPES) + 1
FIRST_TURNS = ("ahead", "left", "right", "behind")


class RoomLabels(gymnasium.ObservationWrapper):
    def __init__(self, env: gymnasium.Env, grid: int) -> None:
        super().__init__(env)
        height, width = env.observation_space["rgb"].shape[:2]
        if grid < 1 or height % grid or width % grid:
            raise UserError(f"env.room_labels={grid} must divide the {height}x{width} frame into cells")
        self.grid = grid
        # each pixel's cell, row-major: the label's shares are a bincount over (cell, class)
        rows, columns = np.arange(height)[:, None] // (height // grid), np.arange(width) // (width // grid)
        self._cell = rows * grid + columns
        self._cell_pixels = float(height // grid * (width // grid))
        self.observation_space = spaces.Dict({
            **env.observation_space.spaces,
            "room_types": spaces.Box(0.0, 1.0, (grid, grid, NUM_CLASSES), np.float32),
            "goal_type": spaces.Discrete(len(ROOM_TYPES)),
            "next_type": spaces.Discrete(len(ROOM_TYPES)),
            "first_turn": spaces.Discrete(len(FIRST_TURNS)),
            "goal_object": spaces.Box(0.0, 1.0, (grid, grid), np.float32),
        })
        # per scene path: (house, room of each box, type of each room with "other" appended last,
        # object of each box, -1 for none and a last -1 for pixels that show no box)
        self._houses: dict[str, tuple[House, np.ndarray, np.ndarray, np.ndarray]] = {}
        # the episode's own labels, (episode, goal room, first turn, goal object): a fifth of a
        # step's labelling
        self._episode: tuple[Any, int, int, int] | None = None

    def _house(self, path: str) -> tuple[House, np.ndarray, np.ndarray, np.ndarray]:
        if path not in self._houses:
            house = House.from_sidecar(load_sidecar(Path(path)))
            room_type = np.array([ROOM_TYPES.index(r.type) for r in house.rooms] + [len(ROOM_TYPES)])
            self._houses[path] = (house, np.array([b.room for b in house.boxes]), room_type,
                                  np.array([b.object for b in house.boxes] + [-1]))
        return self._houses[path]

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        sim = self.env.unwrapped.sim
        house, box_room, room_type, box_object = self._house(str(sim.scene.spec.path))
        if sim.scene.renderer.box is None:
            raise UserError(f"room labels need the box renderer, which scene {sim.scene.spec.path} lacks")
        ids = sim.scene.renderer.box.box_ids(sim.eye, sim.state.heading, sim.sensors.rgb_camera)
        pixel_type = room_type[np.where(ids >= 0, box_room[np.maximum(ids, 0)], -1)]
        g = self.grid
        counts = np.bincount((self._cell * NUM_CLASSES + pixel_type).ravel(), minlength=g * g * NUM_CLASSES)
        shares = (counts.reshape(g, g, NUM_CLASSES) / self._cell_pixels).astype(np.float32)
        episode, goal = self.env.unwrapped.episode, self.env.unwrapped.goal
        if self._episode is None or self._episode[0] is not episode:
            self._episode = (episode, int(house.room_at(goal)[0]),
                             first_turn(np.asarray(episode.reference_path),
                                        heading_from_quaternion(episode.start_rotation)),
                             goal_object(house, np.asarray(goal).reshape(-1)))
        _, goal_room, turn, target = self._episode
        on_target = (box_object[ids] == target).ravel()
        object_share = np.bincount(self._cell.ravel(), weights=on_target, minlength=g * g)
        object_share = (object_share.reshape(g, g) / self._cell_pixels).astype(np.float32)
        rooms = house.room_at(np.vstack([sim.state.position, sim.grid.route(sim.state.position, goal)]))
        ahead = rooms[(rooms != rooms[0]) & (rooms >= 0)]
        next_room = int(ahead[0]) if len(ahead) else goal_room
        return {**observation, "room_types": shares, "goal_type": np.int64(room_type[goal_room]),
                "next_type": np.int64(room_type[next_room]), "first_turn": np.int64(turn),
                "goal_object": object_share}


def first_turn(path: np.ndarray, heading: float, ahead: float = 1.0) -> int:
    """``FIRST_TURNS`` index of the direction of the (N, 3) path's point ``ahead`` metres along it,
    seen from its start facing ``heading``: the first leg that ``language.analyse`` describes."""
    xz = path[:, [0, 2]].astype(np.float64)
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xz, axis=0), axis=1))]
    if along[-1] < 1e-6:
        return 0
    target = np.array([np.interp(min(ahead, along[-1]), along, xz[:, k]) for k in (0, 1)]) - xz[0]
    angle = signed_angle(forward_vector(heading)[[0, 2]], target)
    return 0 if abs(angle) < 45 else 3 if abs(angle) >= 135 else 1 if angle > 0 else 2
