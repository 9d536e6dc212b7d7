"""The continuous-pose agent of VLN-CE on a ``NavGrid``, its sensors, and the geodesic expert.

Poses follow habitat: position on the floor (y up), heading about +y with forward = -z at
heading 0 (TURN_LEFT increases it), camera ``sensor_height`` above the position, optional pitch
for RxR's LOOK_UP / LOOK_DOWN. A MOVE_FORWARD walks straight until the grid says stop; with
sliding on (habitat's default, VLN-CE R2R) the rest of the step continues along whichever axis
of the obstacle's edge makes the most progress, with sliding off (RxR-Habitat) the agent stops at
the obstacle. Either way a step never ends off the navigable area.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
import zipfile
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .mesh import SceneMesh, load_mesh
from .navgrid import NavGrid
from .raycast import RayCaster
from .renderer import Boxes, CameraSpec, Renderer, sidecar_path

STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT, LOOK_UP, LOOK_DOWN = range(6)
ACTION_NAMES = ("STOP", "MOVE_FORWARD", "TURN_LEFT", "TURN_RIGHT", "LOOK_UP", "LOOK_DOWN")
_EPS = 1e-6
_MIN_PROGRESS = 0.02  # metres of geodesic progress that make a colliding forward step worth taking
log = logging.getLogger(__name__)


def heading_from_quaternion(q: np.ndarray | list[float]) -> float:
    """Heading (radians about +y) of an [x, y, z, w] rotation, from where it sends forward (-z)."""
    x, y, z, w = (float(v) for v in q)
    # Third column of the rotation matrix, negated: R @ (0, 0, -1).
    fx = -(2 * (x * z + w * y))
    fz = -(1 - 2 * (x * x + y * y))
    return math.atan2(-fx, -fz)


def quaternion_from_heading(heading: float) -> list[float]:
    return [0.0, math.sin(heading / 2), 0.0, math.cos(heading / 2)]


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def forward_vector(heading: float) -> np.ndarray:
    return np.array([-math.sin(heading), 0.0, -math.cos(heading)])


@dataclass(frozen=True)
class SensorSpec:
    """RGB and depth cameras. VLN-CE R2R: RGB 224x224, depth 256x256, HFOV 90, depth 0-10 m,
    camera 1.25 m up (habitat default); RxR-Habitat: 480x640 both, HFOV 79, depth 0.5-5 m, 0.88 m."""

    rgb_size: tuple[int, int] = (224, 224)
    depth_size: tuple[int, int] = (256, 256)
    hfov: float = 90.0
    min_depth: float = 0.0
    max_depth: float = 10.0
    sensor_height: float = 1.25

    @property
    def rgb_camera(self) -> CameraSpec:
        return CameraSpec(*self.rgb_size, self.hfov, self.min_depth, self.max_depth)

    @property
    def depth_camera(self) -> CameraSpec:
        return CameraSpec(*self.depth_size, self.hfov, self.min_depth, self.max_depth)


SENSOR_PRESETS = {
    "r2r": SensorSpec(),
    "rxr": SensorSpec((480, 640), (480, 640), 79.0, 0.5, 5.0, 0.88),
}


@dataclass(frozen=True)
class SceneSpec:
    """How to load a scene and build its grid; the cache key of ``load_scene``."""

    path: str
    up_axis: str = "y"
    cell_size: float = 0.05
    agent_radius: float = 0.1
    agent_height: float = 1.5
    max_climb: float = 0.2
    use_boxes: bool = True
    # a folder of built grids (``NavGrid.save``), keyed by the scene file's bytes and the grid's
    # settings; "" builds the grid from the mesh at every load
    grid_cache: str = ""


@dataclass
class Scene:
    mesh: SceneMesh
    navgrid: NavGrid
    renderer: Renderer
    spec: SceneSpec


_SCENES: OrderedDict[SceneSpec, Scene] = OrderedDict()


def load_scene(spec: SceneSpec, cache_size: int = 32) -> Scene:
    """Mesh, grid and renderer of a scene, cached per process (least recently used scenes beyond
    ``cache_size`` are dropped): vector-env workers each load the scenes of their own episodes
    once, even when shuffled episodes hop between scenes every reset."""
    scene = _SCENES.get(spec)
    if scene is not None:
        _SCENES.move_to_end(spec)
        return scene
    scene = _load_scene(spec)
    _SCENES[spec] = scene
    while len(_SCENES) > max(1, cache_size):
        _SCENES.popitem(last=False)
    return scene


def clear_scene_cache() -> None:
    """Forget every loaded scene (a generator building one house per job keeps memory flat)."""
    _SCENES.clear()


# The name functools.lru_cache gives it, which callers written against an lru_cache use.
load_scene.cache_clear = clear_scene_cache  # type: ignore[attr-defined]


def _load_scene(spec: SceneSpec) -> Scene:
    path = Path(spec.path)
    mesh = load_mesh(path, spec.up_axis)
    caster = RayCaster(mesh)
    grid = _grid(spec, mesh)
    side = sidecar_path(path)
    boxes = Boxes.load(side, spec.up_axis) if spec.use_boxes and side.is_file() else None
    return Scene(mesh, grid, Renderer(mesh, boxes, caster), spec)


@functools.cache
def _grid_code_digest() -> bytes:
    """The modules that build a grid from a scene file, hashed once per process."""
    return hashlib.sha256(b"".join(Path(__file__).with_name(name).read_bytes()
                                   for name in ("navgrid.py", "raycast.py", "mesh.py"))).digest()


def _grid(spec: SceneSpec, mesh: SceneMesh) -> NavGrid:
    """The scene's grid, from ``spec.grid_cache`` where it was saved before (a file that does not
    load is built and written again)."""
    def build() -> NavGrid:
        return NavGrid.from_mesh(mesh, cell_size=spec.cell_size, agent_radius=spec.agent_radius,
                                 agent_height=spec.agent_height, max_climb=spec.max_climb)

    if not spec.grid_cache:
        return build()
    key = hashlib.sha256(Path(spec.path).read_bytes())
    key.update(_grid_code_digest())  # a grid built by other code is another grid
    settings = (spec.up_axis, spec.cell_size, spec.agent_radius, spec.agent_height, spec.max_climb)
    key.update(repr(settings).encode())
    cached = Path(spec.grid_cache).expanduser() / f"{Path(spec.path).stem}-{key.hexdigest()[:16]}.npz"
    if cached.is_file():
        try:
            return NavGrid.load(cached, str(spec.path))
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as err:
            log.warning("navigation grid %s does not load (%s); building it again", cached, err)
    grid = build()
    try:
        grid.save(cached)
    except OSError as err:  # a read-only cache costs the build, not the run
        log.warning("navigation grid %s not saved (%s)", cached, err)
    return grid


@dataclass
class AgentState:
    position: np.ndarray
    heading: float
    pitch: float = 0.0
    path: list[list[float]] = field(default_factory=list)


class Simulator:
    def __init__(self, scene: Scene, sensors: SensorSpec = SENSOR_PRESETS["r2r"], *,
                 forward_step: float = 0.25, turn_angle: float = 15.0, tilt_angle: float = 30.0,
                 allow_sliding: bool = True) -> None:
        self.scene = scene
        self.grid = scene.navgrid
        self.sensors = sensors
        self.forward_step = forward_step
        self.turn = math.radians(turn_angle)
        self.tilt = math.radians(tilt_angle)
        self.allow_sliding = allow_sliding
        self.state = AgentState(np.zeros(3), 0.0)

    def reset(self, position: np.ndarray, heading: float) -> None:
        pos = np.asarray(position, dtype=np.float64).copy()
        node = self.grid.node_of(pos)[0]
        if node >= 0:
            pos[1] = self.grid.positions[node, 1]
        self.state = AgentState(pos, wrap_angle(heading), 0.0, [pos.tolist()])

    def move(self, position: np.ndarray, heading: float) -> tuple[np.ndarray, bool]:
        """Where MOVE_FORWARD from this pose ends, and whether it hit something."""
        target = position + forward_vector(heading) * self.forward_step
        end = self.grid.trace(position, target)
        if np.hypot(*(target - end)[[0, 2]]) < 1e-6:
            return end, False
        if self.allow_sliding:
            rest = target - end
            best, best_gain = end, 0.0
            for axis in (0, 2):
                slide = end.copy()
                slide[axis] += rest[axis]
                cand = self.grid.trace(end, slide)
                gain = float(np.dot((cand - end)[[0, 2]], rest[[0, 2]]))
                if gain > best_gain + 1e-9:
                    best, best_gain = cand, gain
            end = best
        return end, True

    def step(self, action: int) -> bool:
        """Apply an action; returns whether a forward step collided. STOP does nothing here."""
        s = self.state
        collided = False
        if action == MOVE_FORWARD:
            s.position, collided = self.move(s.position, s.heading)
            s.path.append(s.position.tolist())
        elif action == TURN_LEFT:
            s.heading = wrap_angle(s.heading + self.turn)
        elif action == TURN_RIGHT:
            s.heading = wrap_angle(s.heading - self.turn)
        elif action == LOOK_UP:
            s.pitch = min(s.pitch + self.tilt, math.pi / 2)
        elif action == LOOK_DOWN:
            s.pitch = max(s.pitch - self.tilt, -math.pi / 2)
        return collided

    @property
    def eye(self) -> np.ndarray:
        return self.state.position + np.array([0.0, self.sensors.sensor_height, 0.0])

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and normalised depth (H, W, 1) float32; one cast when both
        cameras are the same."""
        s, r = self.state, self.scene.renderer
        rgb_cam, depth_cam = self.sensors.rgb_camera, self.sensors.depth_camera
        rgb, depth = r.render(self.eye, s.heading, s.pitch, rgb_cam)
        if depth_cam != rgb_cam:
            _, depth = r.render(self.eye, s.heading, s.pitch, depth_cam)
        return rgb, depth


class ShortestPathFollower:
    """The expert: habitat's ShortestPathFollower in geodesic-path mode, on the grid.

    STOP within ``goal_radius`` (geodesic; VLN-CE's oracle action sensor uses 0.5 m), else turn
    towards the first corner of the straight shortest path, else MOVE_FORWARD. As habitat's, it
    goes forward once the heading error is within ``forward_tolerance`` turns (one). Half a turn,
    this follower's first bound, made it zigzag: a bearing near the middle of two headings
    crosses it at every step, so half its actions were turns (``benchmarks/expert.py``). A
    forward step that collides counts only if it still brings the agent closer to the goal
    (geodesic): sliding along a wall does, walking into one does not (then it turns towards the
    waypoint), and a step that slides into the wall past a corner a few centimetres ahead cannot
    trap it turning back and forth between two blocked headings. Without sliding two neighbouring
    headings around the waypoint's bearing can both be blocked (a doorway's jamb a few centimetres
    ahead): turning back from the second to the first would repeat for ever, so there it turns on,
    the same way, to the nearest heading whose step makes progress, and walks.
    """

    def __init__(self, sim: Simulator, goal_radius: float = 0.5, forward_tolerance: float = 1.0) -> None:
        self.sim = sim
        self.goal_radius = goal_radius
        self.forward_tolerance = forward_tolerance
        self._waypoint: np.ndarray | None = None
        self._goal: np.ndarray | None = None
        # where a blocked step made it turn, which way, and whether it now turns on that way until
        # a step makes progress (it only holds while the agent stands there)
        self._blocked: tuple[np.ndarray, int, bool] | None = None

    def waypoint(self, goal: np.ndarray) -> np.ndarray | None:
        """The corner to steer at. The last one is reused while it is still visible, not yet
        reached and still on a shortest path (its detour within two cells), which saves the
        path search on most steps."""
        grid, pos = self.sim.grid, self.sim.state.position
        wp = self._waypoint
        if wp is not None and self._goal is not None and np.array_equal(goal, self._goal):
            ahead = math.hypot(wp[0] - pos[0], wp[2] - pos[2])
            if ahead > self.sim.forward_step:
                via = ahead + grid.geodesic_distance(wp, goal)
                if via <= grid.geodesic_distance(pos, goal) + 2 * grid.cell_size and \
                        grid.segment_clear(pos, wp, grid.cell_size / 2):
                    return wp
        self._goal = np.array(goal, dtype=np.float64)
        self._waypoint = grid.next_waypoint(pos, goal)
        return self._waypoint

    def next_action(self, goal: np.ndarray) -> int:
        sim, grid = self.sim, self.sim.grid
        s = sim.state
        if abs(s.pitch) > _EPS:
            return LOOK_DOWN if s.pitch > 0 else LOOK_UP
        here = grid.geodesic_distance(s.position, goal)
        if here <= self.goal_radius:
            return STOP
        wp = self.waypoint(goal)
        if wp is None:
            return STOP
        d = wp - s.position
        if math.hypot(d[0], d[2]) < _EPS:
            return MOVE_FORWARD
        alpha = wrap_angle(math.atan2(-d[0], -d[2]) - s.heading)
        turn = TURN_LEFT if alpha > 0 else TURN_RIGHT
        blocked = self._blocked
        if blocked is not None and not np.array_equal(blocked[0], s.position):
            blocked = None
        escaping = blocked is not None and blocked[2]
        if abs(alpha) <= self.forward_tolerance * sim.turn + _EPS or escaping:
            end, collided = sim.move(s.position, s.heading)
            # escaping, only a step that makes progress will do (as ``_opens`` promised)
            if (not collided and not escaping) or grid.geodesic_distance(end, goal) < here - _MIN_PROGRESS:
                self._blocked = None
                return MOVE_FORWARD
            back = blocked is not None and blocked[1] != turn
            if escaping or (back and self._opens(goal, here, blocked[1])):
                self._blocked = (blocked[0], blocked[1], True)
                return blocked[1]
            self._blocked = (s.position.copy(), turn, False)
        return turn

    def _opens(self, goal: np.ndarray, here: float, turn: int) -> bool:
        """Whether turning on with ``turn`` reaches, within half a circle, a heading whose step
        makes progress (so that the escape ends)."""
        sim, s = self.sim, self.sim.state
        sign = 1.0 if turn == TURN_LEFT else -1.0
        for k in range(1, int(round(math.pi / sim.turn)) + 1):
            end, _ = sim.move(s.position, wrap_angle(s.heading + sign * k * sim.turn))
            if sim.grid.geodesic_distance(end, goal) < here - _MIN_PROGRESS:
                return True
        return False


def expert_trajectory(sim: Simulator, goal: np.ndarray, goal_radius: float = 0.5,
                      max_steps: int = 500) -> tuple[list[int], list[list[float]]]:
    """Run the expert from the simulator's current state to STOP: its actions (ending with STOP
    when reached) and the positions visited (start included), as in VLN-CE ``_gt`` files."""
    follower = ShortestPathFollower(sim, goal_radius)
    actions: list[int] = []
    locations = [sim.state.position.tolist()]
    for _ in range(max_steps):
        action = follower.next_action(goal)
        actions.append(action)
        if action == STOP:
            break
        sim.step(action)
        if action == MOVE_FORWARD:
            locations.append(sim.state.position.tolist())
    return actions, locations
