"""``run(cfg)``: build every component from the composed config, train, evaluate, write results.

The order matters and is the data flow of DESIGN.md: the benchmark first (encoders build their
vocabularies from its training split), then encoders, policy (which needs the encoders and the aux
selection for its belief modules), aux tasks (sized by the policy), trainer. Whatever happens, the
run dir ends with a ``results.json`` saying ``ok`` or ``failed`` and why, so ``vln table`` can read
a sweep in which one job failed.
"""

from __future__ import annotations

import logging
import time
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from vln import distributed, plugin_manager, preemption
from vln.checkpoints import CheckpointManager, load_weights
from vln.errors import UserError
from vln.interfaces import TrainContext
from vln.io import atomic_write_json, atomic_write_jsonl
from vln.seeding import seed_everything

log = logging.getLogger("vln")
RESULTS = "results.json"
EPISODES = "episodes.jsonl"


class MultiLogger:
    """Fans every call out to each selected logger (``logger=[local,wandb]``)."""

    def __init__(self, loggers: Sequence[Any]) -> None:
        self.loggers = list(loggers)
        self.last_step = 0  # eval metrics go after it, so step-monotonic loggers (wandb) take them

    def log_config(self, config: dict[str, Any]) -> None:
        for lg in self.loggers:
            lg.log_config(config)

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None:
        self.last_step = max(self.last_step, step)
        for lg in self.loggers:
            lg.log_metrics(step, metrics)

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        for lg in self.loggers:
            lg.log_artifact(path, name)

    def finish(self) -> None:
        for lg in self.loggers:
            lg.finish()


def choices(cfg: DictConfig, experiment: str | None = None) -> dict[str, Any]:
    """The composed option of each group, as a reader of the results table names the row."""
    out: dict[str, Any] = {}
    for group in ("env", "encoder", "visual", "policy", "trainer"):
        node = cfg.get(group)
        out[group] = node.name if node is not None else None
    out["aux"] = sorted(cfg.get("aux") or {})
    out["logger"] = sorted(cfg.get("logger") or {})
    out["experiment"] = cfg.get("experiment_name") or experiment
    return out


def _build(kind: str, node: Any, **context: Any) -> Any:
    return plugin_manager.load().get(kind, node.name).build(node, **context)


def run(cfg: DictConfig, run_dir: Path, hydra_info: dict[str, Any] | None = None) -> dict[str, Any]:
    """Train (unless ``cfg.train`` is false) and evaluate; returns what ``results.json`` holds."""
    hydra_info = hydra_info or {}
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    distributed.init(cfg)  # torchrun / multi-task submitit: join the group; rank 0 writes the files
    preemption.install_from(cfg)
    main = distributed.is_main()
    started = time.time()
    record: dict[str, Any] = {
        "status": "running",
        "choices": choices(cfg, hydra_info.get("experiment")),
        "overrides": list(hydra_info.get("overrides", [])),
        "seed": int(cfg.seed),
    }
    if main:
        atomic_write_json(run_dir / RESULTS, record)
    registry = plugin_manager.load()
    container = OmegaConf.to_container(cfg, resolve=True)
    loggers = MultiLogger(
        registry.get("loggers", cfg.logger[name].name).build(
            cfg.logger[name], run_dir=run_dir, config=container, choices=record["choices"], hydra=hydra_info
        )
        for name in ((cfg.get("logger") or {}) if main else {})
    )
    try:
        loggers.log_config(container)
        record.update(_run(cfg, run_dir, loggers))
        record["status"] = "ok"
    except BaseException as exc:
        record["status"] = "preempted" if isinstance(exc, preemption.Preempted) else "failed"
        record["error"] = f"{type(exc).__name__}: {exc}"
        if not isinstance(exc, (UserError, preemption.Preempted)):
            record["traceback"] = traceback.format_exc()
        raise
    finally:
        preemption.uninstall()
        record["wall_time_s"] = round(time.time() - started, 2)
        if main:
            atomic_write_json(run_dir / RESULTS, record)
        loggers.finish()
    return record


def _run(cfg: DictConfig, run_dir: Path, logger: MultiLogger) -> dict[str, Any]:
    import torch

    from vln import circling
    from vln.evaluation import evaluate_splits, stop_bias, write_rxr_predictions

    seed_everything(int(cfg.seed))
    if cfg.get("num_threads"):
        torch.set_num_threads(int(cfg.num_threads))
    data_dir = Path(cfg.data_dir).expanduser()
    cache_dir = Path(cfg.cache_dir).expanduser()
    benchmark = _build("envs", cfg.env, seed=int(cfg.seed), data_dir=data_dir, cache_dir=cache_dir)
    encoder = (_build("instruction_encoders", cfg.encoder, benchmark=benchmark, cache_dir=cache_dir)
               if cfg.get("encoder") is not None else None)
    visual = (_build("visual_encoders", cfg.visual, benchmark=benchmark)
              if cfg.get("visual") is not None else None)
    aux_cfg = OmegaConf.create({"tasks": cfg.get("aux") or {}, "fusion": cfg.aux_fusion})
    policy = _build("policies", cfg.policy, benchmark=benchmark, instruction_encoder=encoder,
                    visual_encoder=visual, aux_cfg=aux_cfg)
    aux_tasks = {
        name: _build("aux_tasks", node, belief_size=policy.belief_size, visual_size=policy.visual_size,
                     num_actions=policy.num_actions)
        for name, node in (cfg.get("aux") or {}).items()
    }
    checkpoints = distributed.main_only(CheckpointManager(run_dir, keep=int(cfg.keep_checkpoints)))
    if cfg.get("checkpoint"):
        state = checkpoints.load(Path(cfg.checkpoint).expanduser())
        load_weights(policy, state["policy"], cfg.checkpoint)
        for name, task in aux_tasks.items():
            if name in state.get("aux", {}):
                load_weights(task, state["aux"][name], cfg.checkpoint)
        log.info("loaded weights from %s", cfg.checkpoint)
    seed_everything(int(cfg.seed))
    if cfg.train and cfg.get("trainer") is not None:
        trainer = _build("trainers", cfg.trainer)
        ctx = TrainContext(cfg=cfg, benchmark=distributed.shard(benchmark), policy=policy,
                           aux_tasks=aux_tasks, logger=logger, run_dir=run_dir, checkpoints=checkpoints,
                           seed=int(cfg.seed), device=cfg.device)
        trainer.fit(ctx)
        checkpoints.save(-1, {"policy": policy.state_dict(),
                              "aux": {n: t.state_dict() for n, t in aux_tasks.items()}}, tag="final")

    splits = list(cfg.eval.splits) if cfg.eval.get("splits") else list(benchmark.eval_splits)
    unknown = [s for s in splits if s not in benchmark.eval_splits and s != benchmark.train_split]
    if unknown:
        raise UserError(f"unknown eval split(s) {unknown} for env {cfg.env.name}; "
                        f"available: {list(benchmark.eval_splits)}")
    results: dict[str, dict[str, float]] = {}
    episodes: list[dict[str, Any]] = []
    policy.eval()
    options = {"num_envs": int(cfg.eval.num_envs), "async_envs": bool(cfg.eval.async_envs),
               "deterministic": bool(cfg.eval.deterministic), "max_episodes": cfg.eval.get("max_episodes"),
               "circling": circling.from_config(cfg.eval, benchmark),
               "logit_bias": stop_bias(cfg.eval.stop_bias, benchmark.action_names)}
    outcomes = evaluate_splits(policy, benchmark, splits, processes=int(cfg.eval.get("processes") or 1),
                               seed=int(cfg.seed), **options)
    for split, (aggregate, records) in zip(splits, outcomes, strict=True):
        results[split] = aggregate
        episodes.extend({"split": split, **r} for r in records)
        logger.log_metrics(logger.last_step + 1, {f"eval/{split}/{k}": v for k, v in aggregate.items()})
        if distributed.is_main():
            write_rxr_predictions(records, run_dir / f"predictions_{split}.jsonl")
        log.info("%s: %s", split, " ".join(f"{k}={v:.3f}" for k, v in aggregate.items()))
    if distributed.is_main():
        atomic_write_jsonl(run_dir / EPISODES, episodes)
    return {"splits": results, "table_metrics": list(benchmark.table_metrics),
            "eval_splits": splits, "benchmark": benchmark.name}

