"""Score a policy on a split: every episode exactly once, per-episode records and their means.

The split is sharded over ``num_envs`` sub-environments (env i plays episodes i, i+N, ...), and
each sub-environment plays exactly its shard, so the result does not depend on how many processes
ran it. Each finished episode is checked against the split's episode list: an env that skipped or
repeated an episode would otherwise bias the means silently.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from vln import preemption
from vln.errors import UserError
from vln.io import atomic_write_text
from vln.metrics import summarize
from vln.progress import progress
from vln.rollout import make_vector_env, run_episodes


def evaluate(policy: Any, benchmark: Any, split: str, *, num_envs: int = 1, async_envs: bool = True,
             deterministic: bool = True,
             max_episodes: int | None = None, seed: int = 0, stop_checks: int = 0,
             save: Callable[[], Any] | None = None) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """Aggregate metrics (mean of each, ``vln.metrics.summarize``) and records in split order.

    Sampled decoding (``deterministic=False``) draws from a generator seeded with ``seed``, so it
    repeats too. Records: episode_id, instruction_id, metrics, path, steps.

    After each of the first ``stop_checks`` episodes a stop signal ends the run
    (``vln.preemption.check(save)``), so that a signal during minutes of evaluation is heeded
    within one episode. ``save`` checkpoints what a trainer's selection pass needs to start over;
    the run's final evaluation has nothing to save (None).
    """
    episodes = list(benchmark.episodes(split))
    total = len(episodes) if max_episodes is None else min(int(max_episodes), len(episodes))
    if total < 1:
        raise UserError(f"split '{split}' of {benchmark.name} has no episodes to evaluate")
    num_envs = max(1, min(int(num_envs), total))
    quotas = [len(range(i, total, num_envs)) for i in range(num_envs)]
    generator = torch.Generator().manual_seed(seed)
    records: list[dict[str, Any] | None] = [None] * total
    was_training = policy.training
    policy.eval()
    envs = make_vector_env(benchmark, split, num_envs, seed=seed, shuffle=False,
                           asynchronous=None if async_envs else False)
    if not getattr(policy, "uses_expert", False):
        envs.set_attr("compute_expert", False)  # VLNCEEnv's expert is a third of a step
    successes, played = 0.0, 0
    try:
        with progress(total, f"eval {split}") as bar:
            for i, k, episode in run_episodes(policy, envs, quotas, deterministic=deterministic,
                                              generator=generator, seed=seed, keep_obs=False):
                index = i + k * num_envs
                info = episode.infos[0]
                expected = str(episodes[index].episode_id)
                if str(info.get("episode_id")) != expected:
                    raise UserError(f"eval {split}: sub-env {i} played episode {info.get('episode_id')!r} "
                                    f"where episode {expected!r} was due (does make_env cycle rank::world?)")
                if "metrics" not in info:
                    raise UserError(f"eval {split}: episode {expected} ended without info['metrics']")
                records[index] = {
                    "episode_id": expected,
                    "instruction_id": str(info.get("instruction_id", episodes[index].instruction_id)),
                    "metrics": {k: float(v) for k, v in info["metrics"].items()},
                    "path": info.get("path"),
                    "steps": episode.num_steps,
                }
                successes += float(info["metrics"].get("sr", 0.0))
                played += 1
                bar.advance()
                bar.set(sr=successes / played)
                if played <= stop_checks:
                    preemption.check(save)
    finally:
        envs.close()
        policy.train(was_training)
    done = [r for r in records if r is not None]
    return summarize(r["metrics"] for r in done), done


def write_rxr_predictions(records: Sequence[dict[str, Any]], path: str | Path) -> int:
    """The RxR-Habitat submission file: one ``{"instruction_id", "path"}`` JSON object a line.

    Numeric ids are written as integers (what the RxR evaluation server reads), lines sorted by id.
    Records without a path (benchmarks that have none) are left out; returns how many were written.
    """
    lines = []
    for record in records:
        if record.get("path") is None:
            continue
        iid = str(record["instruction_id"])
        lines.append({"instruction_id": int(iid) if iid.isdigit() else iid, "path": record["path"]})
    lines.sort(key=lambda r: (isinstance(r["instruction_id"], str), r["instruction_id"]))
    atomic_write_text(path, "".join(json.dumps(line) + "\n" for line in lines))
    return len(lines)
