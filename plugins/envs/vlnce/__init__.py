"""VLN-CE without habitat-sim: scene meshes, a navigability grid, ray-cast RGB-D, a geodesic expert,
and the R2R_VLNCE / RxR_VLNCE episode formats, as the ``vlnce`` env plugin.

Modules: ``mesh`` (load any mesh trimesh reads into habitat's frame), ``navgrid`` (``NavGrid``),
``simulator`` (agent, sensors, ``ShortestPathFollower``), ``renderer`` (embree and the exact
box renderer, whose sidecar format generators write), ``episodes`` (readers and ``write_r2r``),
``env`` (``gymnasium.make("vln/VLNCE-v0")``), ``benchmark`` (``VLNCEBenchmark``), ``topdown``.

This registration module imports only the config dataclass: numpy, trimesh, embree and gymnasium
load when the factory runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from vln import hookimpl

from .config import SimSettings, VLNCEConfig, settings_from_config

__all__ = ["SimSettings", "VLNCEConfig", "make_benchmark", "register_envs"]


def make_benchmark(cfg: Any, *, seed: int = 0, data_dir: Path | None = None, cache_dir: Path | None = None,
                   **_: Any) -> Any:
    """Factory of ``env=vlnce``: a ``VLNCEBenchmark`` over ``cfg.data_root`` (default ``data_dir``)."""
    from .benchmark import VLNCEBenchmark

    root = Path(cfg.data_root) if cfg.data_root else Path(data_dir or ".")
    return VLNCEBenchmark(root / cfg.episodes_dir, root / cfg.scenes_dir, dataset=cfg.dataset,
                          settings=settings_from_config(cfg, cache_dir), train_split=cfg.train_split,
                          eval_splits=tuple(cfg.eval_splits), roles=tuple(cfg.roles),
                          languages=tuple(cfg.languages), skip_invalid=bool(cfg.skip_invalid))


@hookimpl
def register_envs(register: Any) -> None:
    register("vlnce", make_benchmark, VLNCEConfig)
