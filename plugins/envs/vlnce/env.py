"""The gymnasium environment of VLN-CE on the mesh simulator (``gymnasium.make("vln/VLNCE-v0")``).

Observation and info follow ``vln.interfaces``: ``rgb`` uint8 (H, W, 3), ``depth`` float32
(H, W, 1) in [0, 1], ``blocked`` (1 when the last action was a MOVE_FORWARD that moved the agent less
than half a step: a bump sensor, since a door jamb beside the body is outside the camera's view
while it holds the agent), ``instruction`` (a ``Text`` space whose charset is every character of the
split, so all sub-environments of a vector env share one space); info carries ``expert_action``,
``geodesic_distance``, ``episode_id``, ``instruction_id`` every step and ``metrics`` + ``path`` when
the episode ends (``terminated`` on STOP, ``truncated`` at ``max_steps``). ``compute_expert =
False`` (what evaluation sets, ``envs.set_attr("compute_expert", False)``, for a policy that does
not read the expert) leaves ``expert_action`` out: the follower's path search is a third of an
evaluation step.

Reward (for RL trainers and ``trainer.rl_weight``; VLN-CE's imitation learners ignore it), by
``SimSettings.reward``: ``distance``, the reduction of the geodesic distance to the goal each step,
plus ``slack_reward`` per step and ``success_reward`` on a successful STOP (habitat's navigation
reward); ``ndtw``, the step's gain in the nDTW of the path so far (Ilharco et al. 2019), which sums
over an episode to its nDTW less that of standing at the start (a path that wanders off the
reference loses what it had), and ``success_reward`` on a successful STOP too: no step of the path
pays a STOP, so without it a policy gradient learns not to stop.

Vector envs: under ``AsyncVectorEnv`` pass ``shared_memory=False``. gymnasium 1.4 reads ``Text``
observations out of shared memory once, when the vector env is built, so every later
instruction would come back blank; without shared memory they are pickled and batched as a
tuple of str (``SyncVectorEnv`` batches them the same way).

Episodes: the sub-environment of rank r out of w plays episodes r, r + w, ... of the split in order
(or in a per-cycle shuffle of that shard drawn from the seed). ``reset(seed=s)`` restarts the cycle
(so equal seeds give equal episodes, as gymnasium's checker requires); ``reset()`` moves on to the
next episode; ``reset(options={"episode_index": i})`` plays episode i of the split.
"""

from __future__ import annotations

import logging
import math
import string
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from vln import metrics
from vln.errors import UserError

from .config import SimSettings
from .episodes import VLNEpisode, check_start
from .simulator import (
    ACTION_NAMES,
    MOVE_FORWARD,
    STOP,
    SceneSpec,
    SensorSpec,
    ShortestPathFollower,
    Simulator,
    heading_from_quaternion,
    load_scene,
)
from .topdown import topdown_map

ENV_ID = "vln/VLNCE-v0"
# Geodesic distance reported to the metrics for an agent cut off from the goal (inf would poison
# the split means); far beyond the success distance and any house.
UNREACHABLE_DISTANCE = 1000.0
log = logging.getLogger(__name__)


def instruction_space(episodes: Sequence[VLNEpisode]) -> spaces.Text:
    chars = set(string.ascii_letters + string.digits + string.punctuation + " ")
    longest = 1
    for ep in episodes:
        chars.update(ep.instruction)
        longest = max(longest, len(ep.instruction))
    max_length = 1024 * math.ceil(longest / 1024)
    return spaces.Text(max_length=max_length, min_length=0, charset="".join(sorted(chars)))


def scene_spec(ep: VLNEpisode, s: SimSettings) -> SceneSpec:
    return SceneSpec(ep.scene_path, s.up_axis, s.cell_size, s.agent_radius, s.agent_height, s.max_climb,
                     s.use_box_renderer, s.grid_cache)


class VLNCEEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, episodes: Sequence[VLNEpisode], settings: SimSettings | None = None, *,
                 rank: int = 0, world: int = 1, seed: int = 0, shuffle: bool = False,
                 skip_invalid: bool = False, render_mode: str | None = None) -> None:
        if not episodes:
            raise UserError("VLNCEEnv needs at least one episode")
        if not 0 <= rank < world:
            raise UserError(f"env rank {rank} out of range for world size {world}")
        self.settings = s = settings or SimSettings()
        self.episodes = list(episodes)
        self.shard = list(range(rank, len(self.episodes), world))
        if not self.shard:
            raise UserError(f"env rank {rank} of {world} has no episodes ({len(self.episodes)} in the split)")
        self.shuffle = shuffle
        self.skip_invalid = skip_invalid
        self.skipped: list[tuple[str, str]] = []
        self.render_mode = render_mode
        self.compute_expert = True
        self.sensors = SensorSpec(s.rgb_size, s.depth_size, s.hfov, s.min_depth, s.max_depth, s.sensor_height)
        self.observation_space = spaces.Dict({
            "rgb": spaces.Box(0, 255, (*s.rgb_size, 3), np.uint8),
            "depth": spaces.Box(0.0, 1.0, (*s.depth_size, 1), np.float32),
            "blocked": spaces.Discrete(2),
            "instruction": instruction_space(self.episodes),
        })
        self.action_space = spaces.Discrete(s.num_actions)
        self.action_names = ACTION_NAMES[: s.num_actions]
        self._base_seed = seed
        self._order = self._cycle_order(seed, 0)
        self._cursor = -1
        self._cycle = 0
        self.sim: Simulator | None = None
        self.episode: VLNEpisode | None = None

    # ------------------------------------------------------------------ episode selection
    def _cycle_order(self, seed: int, cycle: int) -> list[int]:
        if not self.shuffle:
            return list(self.shard)
        rng = np.random.default_rng([seed, cycle])
        return [self.shard[i] for i in rng.permutation(len(self.shard))]

    def _next_index(self) -> int:
        self._cursor += 1
        if self._cursor >= len(self._order):
            self._cycle += 1
            self._cursor = 0
            self._order = self._cycle_order(self._base_seed, self._cycle)
        return self._order[self._cursor]

    def _load(self, index: int) -> None:
        ep = self.episodes[index]
        scene = load_scene(scene_spec(ep, self.settings), self.settings.scene_cache)
        check_start(ep, scene.navgrid)
        s = self.settings
        if self.sim is None or self.sim.scene is not scene:
            self.sim = Simulator(scene, self.sensors, forward_step=s.forward_step, turn_angle=s.turn_angle,
                                 tilt_angle=s.tilt_angle, allow_sliding=s.allow_sliding)
        self.episode = ep
        self.sim.reset(np.asarray(ep.start_position), heading_from_quaternion(ep.start_rotation))
        self.follower = ShortestPathFollower(self.sim, s.expert_goal_radius)
        self.goal = np.asarray(ep.goal_position, dtype=np.float64)

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._base_seed, self._cycle, self._cursor = seed, 0, -1
            self._order = self._cycle_order(seed, 0)
        if options and "episode_index" in options:
            index = int(options["episode_index"])
            if not 0 <= index < len(self.episodes):
                raise UserError(f"episode_index {index} out of range: the split has "
                                f"{len(self.episodes)} episodes")
            self._load(index)
        else:
            for _ in range(len(self._order) + 1):
                index = self._next_index()
                try:
                    self._load(index)
                    break
                except UserError as exc:
                    if not self.skip_invalid:
                        raise
                    self.skipped.append((self.episodes[index].episode_id, str(exc)))
                    log.warning("skipped %s (%d skipped so far)", exc, len(self.skipped))
            else:
                raise UserError(f"every episode of this env's shard is invalid (first: {self.skipped[0][1]})")
        self.steps = 0
        self.called_stop = False
        self.ndtw: metrics.NDTWTracker | None = None
        if self.settings.reward == "ndtw":
            reference = self.episode.gt_locations or self.episode.reference_path
            self.ndtw = metrics.NDTWTracker(reference, self.settings.success_distance)
            self.ndtw.add(self.sim.state.position)
        geo = self._geodesic()
        self.geodesics = [geo]
        return self._obs(), self._info(geo)

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self.sim is None:
            raise UserError("VLNCEEnv.step called before reset")
        action = int(action)
        if not self.action_space.contains(action):
            raise UserError(f"action {action} is not one of {list(self.action_names)}")
        s = self.settings
        prev = self.geodesics[-1]
        self.steps += 1
        collided = False
        before = self.sim.state.position.copy()
        if action == STOP:
            self.called_stop = True
        else:
            collided = self.sim.step(action)
        moved = self.sim.state.position - before
        blocked = action == MOVE_FORWARD and math.hypot(moved[0], moved[2]) < s.forward_step / 2
        # Turns repeat the position: the metrics merge repeats; every action appends one.
        if action != MOVE_FORWARD:
            self.sim.state.path.append(self.sim.state.position.tolist())
        geo = self._geodesic()
        self.geodesics.append(geo)
        terminated = self.called_stop
        truncated = not terminated and self.steps >= s.max_steps
        if self.ndtw is not None:
            before = self.ndtw.value
            reward = self.ndtw.add(self.sim.state.position) - before
        else:
            progress = prev - geo if math.isfinite(prev) and math.isfinite(geo) else 0.0
            reward = progress + s.slack_reward
        if terminated and geo < s.success_distance:
            reward += s.success_reward
        info = self._info(geo)
        info["collided"] = collided
        if terminated or truncated:
            info["path"] = [list(p) for p in self.sim.state.path]
            info["metrics"] = self._metrics()
            info["steps"] = self.steps
        return self._obs(blocked), float(reward), terminated, truncated, info

    def _geodesic(self) -> float:
        return float(self.sim.grid.geodesic_distance(self.sim.state.position, self.goal))

    def _obs(self, blocked: bool = False) -> dict[str, Any]:
        rgb, depth = self.sim.observe()
        return {"rgb": rgb, "depth": depth, "blocked": np.int64(blocked),
                "instruction": self.episode.instruction}

    def _info(self, geo: float) -> dict[str, Any]:
        info: dict[str, Any] = {"geodesic_distance": geo, "episode_id": self.episode.episode_id,
                                "instruction_id": self.episode.instruction_id}
        if self.compute_expert:
            info["expert_action"] = int(STOP if self.called_stop else self.follower.next_action(self.goal))
        return info

    def _metrics(self) -> dict[str, float]:
        ep = self.episode
        shortest = ep.geodesic_distance
        if not math.isfinite(shortest):
            shortest = self.geodesics[0]
        geo = np.asarray(self.geodesics, dtype=np.float64)
        geo = np.where(np.isfinite(geo), geo, UNREACHABLE_DISTANCE)
        return metrics.episode_metrics(self.sim.state.path, ep.gt_locations or ep.reference_path, geo,
                                       self.called_stop, shortest, self.settings.success_distance)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.sim is None:
            return None
        ep = self.episode
        return topdown_map(self.sim.grid, reference_path=np.asarray(ep.reference_path),
                           agent_path=np.asarray(self.sim.state.path), goal=self.goal)


def make(**kwargs: Any) -> VLNCEEnv:
    """Entry point of ``gymnasium.make("vln/VLNCE-v0", ...)``: either ``episodes=`` (a list of
    ``VLNEpisode``) or ``episodes_dir=``, ``scenes_dir=``, ``split=`` (+ ``dataset``), plus
    ``settings=`` (``SimSettings``) and the ``VLNCEEnv`` keywords."""
    if "episodes" not in kwargs:
        from .benchmark import VLNCEBenchmark

        try:
            episodes_dir, scenes_dir, split = (kwargs.pop(k) for k in ("episodes_dir", "scenes_dir", "split"))
        except KeyError as exc:
            raise UserError(f"{ENV_ID} needs episodes= or episodes_dir=, scenes_dir=, split= "
                            f"({exc} missing)") from None
        bench = VLNCEBenchmark(episodes_dir, scenes_dir, dataset=kwargs.pop("dataset", "r2r"),
                               settings=kwargs.get("settings"),
                               skip_invalid=kwargs.get("skip_invalid", False))
        kwargs["episodes"] = bench.episodes(split)
    return VLNCEEnv(**kwargs)


if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="vln.plugins.envs.vlnce.env:make", disable_env_checker=True)
