"""Settings of the VLN-CE simulator: the Hydra config (``env=vlnce``) and the resolved settings.

Kept free of numpy/trimesh/gymnasium imports: the plugin's registration module imports it, and
``vln --help`` must stay fast.

Presets follow the VLN-CE task configs: ``r2r`` (vlnce_task.yaml on habitat defaults) RGB
224x224, depth 256x256, HFOV 90, depth 0-10 m, camera 1.25 m, agent radius 0.1 m, height 1.5 m,
TURN 15 degrees, sliding on; ``rxr`` (rxr_vlnce_english_task.yaml) RGB and depth 480x640 (H x W),
HFOV 79, depth 0.5-5 m, camera 0.88 m, agent radius 0.18 m, height 0.88 m, TURN 30 degrees,
LOOK_UP/LOOK_DOWN 30 degrees, sliding off. Any field set in the config overrides its preset.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from vln.errors import UserError

REWARDS = ("distance", "ndtw")


@dataclass(frozen=True)
class SimSettings:
    """Everything the env needs besides its episodes; picklable, so AsyncVectorEnv workers get it."""

    preset: str = "r2r"
    rgb_size: tuple[int, int] = (224, 224)  # (H, W)
    depth_size: tuple[int, int] = (256, 256)
    hfov: float = 90.0
    min_depth: float = 0.0
    max_depth: float = 10.0
    sensor_height: float = 1.25
    agent_radius: float = 0.1
    agent_height: float = 1.5
    max_climb: float = 0.2
    cell_size: float = 0.05
    forward_step: float = 0.25
    turn_angle: float = 15.0
    tilt_angle: float = 30.0
    allow_sliding: bool = True
    look_actions: bool = False  # adds LOOK_UP, LOOK_DOWN (RxR)
    max_steps: int = 500
    up_axis: str = "z"  # Matterport3D .glb files are z-up; generated houses are y-up
    expert_goal_radius: float = 0.5  # VLN-CE's VLN_ORACLE_ACTION_SENSOR.GOAL_RADIUS
    success_distance: float = 3.0
    use_box_renderer: bool = True
    scene_cache: int = 32  # scenes kept loaded per process
    grid_cache: str = ""  # a folder for the scenes' built navigation grids ("": build at every load)
    # the reward of RL trainers: "distance", habitat's (the geodesic distance gained, slack_reward a
    # step), or "ndtw", the nDTW gained (Ilharco et al. 2019); both + success_reward on a successful STOP
    reward: str = "distance"
    success_reward: float = 2.5
    slack_reward: float = -0.01

    @classmethod
    def from_preset(cls, preset: str = "r2r", **overrides: Any) -> SimSettings:
        if preset not in PRESETS:
            raise UserError(f"unknown sensor preset '{preset}'; available: {', '.join(PRESETS)}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise UserError(f"unknown simulator settings: {', '.join(unknown)}")
        return replace(PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None})

    def __post_init__(self) -> None:
        if self.reward not in REWARDS:
            raise UserError(f"unknown env.reward {self.reward!r}; available: {', '.join(REWARDS)}")

    @property
    def num_actions(self) -> int:
        return 6 if self.look_actions else 4


PRESETS: dict[str, SimSettings] = {
    "r2r": SimSettings(),
    "rxr": SimSettings(preset="rxr", rgb_size=(480, 640), depth_size=(480, 640), hfov=79.0, min_depth=0.5,
                       max_depth=5.0, sensor_height=0.88, agent_radius=0.18, agent_height=0.88,
                       turn_angle=30.0, allow_sliding=False, look_actions=True),
}


@dataclass
class VLNCEConfig:
    """``env=vlnce``: real VLN-CE data (R2R_VLNCE_v1-3 or RxR_VLNCE_v0) on scene meshes.

    Paths are relative to ``data_root`` (default: the run's ``data_dir``). Sensor fields left
    null take the ``sensor_preset`` value; ``resolution`` sets RGB and depth to one square size.
    """

    data_root: str | None = None
    dataset: str = "r2r"  # r2r | rxr
    episodes_dir: str = "datasets/R2R_VLNCE_v1-3_preprocessed"
    scenes_dir: str = "scene_datasets"
    train_split: str = "train"
    eval_splits: list[str] = field(default_factory=lambda: ["val_seen", "val_unseen"])
    roles: list[str] = field(default_factory=lambda: ["guide"])  # RxR only
    languages: list[str] = field(default_factory=lambda: ["*"])  # RxR only, e.g. [en-US, en-IN]
    sensor_preset: str = "r2r"  # r2r | rxr
    resolution: int | None = None
    rgb_size: list[int] | None = None  # [H, W]
    depth_size: list[int] | None = None
    hfov: float | None = None
    min_depth: float | None = None
    max_depth: float | None = None
    sensor_height: float | None = None
    agent_radius: float | None = None
    agent_height: float | None = None
    max_climb: float = 0.2
    cell_size: float = 0.05
    forward_step: float = 0.25
    turn_angle: float | None = None
    tilt_angle: float = 30.0
    allow_sliding: bool | None = None
    max_steps: int = 500
    up_axis: str = "z"
    skip_invalid: bool = False
    expert_goal_radius: float = 0.5
    use_box_renderer: bool = True
    # keep each scene's built navigation grid in the run's cache_dir (grids/): a Matterport3D
    # house takes seconds to build each time a process loads it
    grid_cache: bool = True
    reward: str = "distance"  # what RL trainers and trainer.rl_weight learn from (SimSettings)
    success_reward: float = 2.5  # added to either reward on a successful STOP


def grid_folder(enabled: bool, cache_dir: Path | None) -> str:
    """Where the scenes' navigation grids are kept (``SimSettings.grid_cache``): ``grids/`` of the
    run's cache folder, or "" (built at every load) when off or without one."""
    return str(Path(cache_dir) / "grids") if enabled and cache_dir else ""


def settings_from_config(cfg: Any, cache_dir: Path | None = None) -> SimSettings:
    """Resolve a ``VLNCEConfig`` (dataclass or DictConfig) against its preset; grids are cached
    under ``cache_dir`` where it is given."""

    def get(name: str) -> Any:
        return getattr(cfg, name, None)

    rgb = get("rgb_size")
    depth = get("depth_size")
    if get("resolution") is not None:
        rgb = rgb or [get("resolution")] * 2
        depth = depth or [get("resolution")] * 2
    for name, size in (("rgb_size", rgb), ("depth_size", depth)):
        if size is not None and (len(size) != 2 or min(int(s) for s in size) < 1):
            raise UserError(f"env.{name} must be [height, width] with positive sizes, got {list(size)}")
    if get("up_axis") not in ("y", "z"):
        raise UserError(f"env.up_axis must be 'y' or 'z', got {get('up_axis')!r}")
    return SimSettings.from_preset(
        str(get("sensor_preset") or "r2r"),
        rgb_size=tuple(int(s) for s in rgb) if rgb is not None else None,
        depth_size=tuple(int(s) for s in depth) if depth is not None else None,
        hfov=get("hfov"), min_depth=get("min_depth"), max_depth=get("max_depth"),
        sensor_height=get("sensor_height"), agent_radius=get("agent_radius"),
        agent_height=get("agent_height"), max_climb=get("max_climb"), cell_size=get("cell_size"),
        forward_step=get("forward_step"), turn_angle=get("turn_angle"), tilt_angle=get("tilt_angle"),
        allow_sliding=get("allow_sliding"), max_steps=get("max_steps"), up_axis=get("up_axis"),
        expert_goal_radius=get("expert_goal_radius"), use_box_renderer=get("use_box_renderer"),
        grid_cache=grid_folder(bool(get("grid_cache")), cache_dir), reward=get("reward"),
        success_reward=get("success_reward"),
    )
