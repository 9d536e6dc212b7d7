"""Score a policy on a split: every episode exactly once, per-episode records and their means.

The split is sharded over ``num_envs`` sub-environments (env i plays episodes i, i+N, ...), and
each sub-environment plays exactly its shard, so the result does not depend on how many processes
ran it. Where the benchmark's envs play an episode by its index (``plays_episode_index``) the
split is dealt instead: env i starts with episode i and, when done, takes the next one not yet
dealt, so that none idles while another plays a shard of long episodes; greedy, each episode plays
as on its shard. Each finished episode is checked against the split's episode list: an env that skipped
or repeated an episode would otherwise bias the means silently.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import queue as queues
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import torch
from gymnasium.vector import AutoresetMode

from vln import distributed, preemption
from vln.circling import CirclingStop
from vln.errors import UserError
from vln.interfaces import stop_action
from vln.io import atomic_write_text
from vln.metrics import summarize
from vln.progress import progress
from vln.rollout import DEALT_KEY, make_vector_env, run_episodes
from vln.seeding import seed_everything


def evaluate(policy: Any, benchmark: Any, split: str, *, num_envs: int = 1, async_envs: bool = True,
             deterministic: bool = True, circling: CirclingStop | None = None,
             logit_bias: torch.Tensor | None = None, max_episodes: int | None = None, seed: int = 0,
             stop_checks: int = 0, save: Callable[[], Any] | None = None, bar: Any = None
             ) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """Aggregate metrics (mean of each, ``vln.metrics.summarize``) and records in split order.

    Sampled decoding (``deterministic=False``) draws from a generator seeded with ``seed``, so it
    repeats too. ``circling``: STOP once the agent circles (``vln.circling``, ``eval.stop_when_circling``).
    ``logit_bias``: added to the policy's logits before decoding (:func:`stop_bias`).
    Records: episode_id, instruction_id, metrics, path, steps.

    After each of the first ``stop_checks`` episodes a stop signal ends the run
    (``vln.preemption.check(save)``), so that a signal during minutes of evaluation is heeded
    within one episode. ``save`` checkpoints what a trainer's selection pass needs to start over;
    the run's final evaluation has nothing to save (None). ``bar``: report progress there instead of
    on a bar of its own (``evaluate_splits``' workers).
    """
    episodes = list(benchmark.episodes(split))
    total = _count(len(episodes), max_episodes)
    if total < 1:
        raise UserError(f"split '{split}' of {benchmark.name} has no episodes to evaluate")
    num_envs = max(1, min(int(num_envs), total))
    generator = torch.Generator().manual_seed(seed)
    records: list[dict[str, Any] | None] = [None] * total
    was_training = policy.training
    policy.eval()
    # A benchmark whose envs play reset(options={"episode_index": i}) has its split dealt: a
    # sub-environment that is done takes the next episode (run_episodes' deck).
    dealing = bool(getattr(benchmark, "plays_episode_index", False))
    quotas = [1 if dealing else len(range(i, total, num_envs)) for i in range(num_envs)]
    envs = make_vector_env(benchmark, split, num_envs, seed=seed, shuffle=False,
                           asynchronous=None if async_envs else False,
                           autoreset_mode=AutoresetMode.DISABLED if dealing else AutoresetMode.NEXT_STEP)
    if not getattr(policy, "uses_expert", False):
        envs.set_attr("compute_expert", False)  # VLNCEEnv's expert is a third of a step
    successes, played = 0.0, 0
    try:
        with nullcontext(bar) if bar is not None else progress(total, f"eval {split}") as bar:
            for i, k, episode in run_episodes(policy, envs, quotas, deterministic=deterministic,
                                              generator=generator, seed=seed, keep_obs=False,
                                              circling=circling, logit_bias=logit_bias,
                                              deck=iter(range(num_envs, total)) if dealing else None):
                info = episode.infos[0]
                index = int(info.get(DEALT_KEY, i + k * num_envs))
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


def stop_bias(value: float, action_names: Sequence[str]) -> torch.Tensor | None:
    """``eval.stop_bias`` as logits' offsets: ``value`` on STOP, 0 elsewhere; None at 0.

    Not VLN-CE's. Imitation teaches one STOP among some forty steps of an episode, and an agent
    off the expert's states stops too late: the default's paths are twice the routes, and nDTW
    counts every metre. ``value`` multiplies STOP's odds by e^value at every step, about what
    weighing the STOP labels by e^value in training (``trainer.stop_weight``) does to a fitted
    policy's odds, but chosen on a trained checkpoint by ``vln eval`` rather than by a training run.
    """
    value = float(value)
    if not math.isfinite(value):
        raise UserError(f"eval.stop_bias must be a finite number, got {value}")
    if value == 0.0:
        return None
    bias = torch.zeros(len(action_names))
    bias[stop_action(action_names, "eval.stop_bias")] = value
    return bias


def _count(available: int, max_episodes: int | None) -> int:
    """How many of a split's ``available`` episodes an evaluation plays."""
    return available if max_episodes is None else min(int(max_episodes), available)


def evaluate_splits(policy: Any, benchmark: Any, splits: Sequence[str], *, processes: int = 1, seed: int = 0,
                    **kwargs: Any) -> list[tuple[dict[str, float], list[dict[str, Any]]]]:
    """:func:`evaluate` of each split, seeded with ``seed`` first, in split order.

    With ``processes`` > 1 (and fork, so that the workers share the trained policy without a copy
    on disk) up to that many splits run at once, each in a worker process, on one progress bar;
    otherwise one after the other, each over this rank's share in a distributed run.
    A split's result does not depend on where it ran; the default run's two splits took a fifth
    of its wall time one after the other on one of the machine's two cores (README, Agents).
    """
    if (processes <= 1 or len(splits) < 2 or distributed.world() > 1
            or "fork" not in multiprocessing.get_all_start_methods()):
        outcomes = []
        for split in splits:  # each over this rank's share, the signal heeded after every episode
            seed_everything(seed)
            outcomes.append(distributed.evaluate(evaluate, policy, benchmark, split, preemptible=True,
                                                 **kwargs))
        return outcomes
    context = multiprocessing.get_context("fork")
    tasks, reports = context.Queue(), context.Queue()
    for task in enumerate(splits):
        tasks.put(task)
    n_workers = min(int(processes), len(splits))
    # The run's torch threads shared out: a worker that kept them all would spin against the others.
    threads = max(1, torch.get_num_threads() // n_workers)
    # Forked before the bar starts its refresh thread, so no worker inherits a lock that thread held.
    args = (tasks, reports, policy, benchmark, seed, threads, kwargs)
    workers = [context.Process(target=_worker, args=args) for _ in range(n_workers)]
    for worker in workers:
        tasks.put(None)
        worker.start()
    total = sum(_count(len(benchmark.episodes(s)), kwargs.get("max_episodes")) for s in splits)
    results: dict[int, tuple[dict[str, float], list[dict[str, Any]]]] = {}
    try:
        with progress(total, f"eval {' + '.join(splits)}") as bar:
            while len(results) < len(splits):
                try:
                    kind, index, *payload = reports.get(timeout=1.0)
                except queues.Empty:
                    preemption.check(None)
                    dead = [w.exitcode for w in workers if w.exitcode not in (None, 0)]
                    if dead:
                        left = [s for i, s in enumerate(splits) if i not in results]
                        raise UserError(f"an evaluation worker died with exit code {dead[0]} "
                                        f"(splits {left} unfinished)") from None
                    continue
                if kind == "progress":
                    bar.set(**{f"{splits[index]} {k}": v for k, v in payload[1].items()})
                    bar.advance(payload[0])
                elif kind == "done":
                    results[index] = payload[0], payload[1]
                else:
                    raise UserError(f"eval {splits[index]}: {payload[0]}")
    finally:
        for worker in workers:
            if worker.is_alive() and len(results) < len(splits):
                worker.terminate()
            worker.join()
    return [results[i] for i in range(len(splits))]


class _ReportBar:
    """A worker's progress bar: the parent draws one bar for all splits. An episode's count goes
    with the fields ``evaluate`` sets after it, so the parent's bar never shows a stale SR."""

    def __init__(self, reports: Any, index: int) -> None:
        self.reports, self.index, self.done = reports, index, 0

    def advance(self, n: int = 1) -> None:
        self.done += n

    def set(self, **fields: Any) -> None:
        self.reports.put(("progress", self.index, self.done, fields))
        self.done = 0


def _worker(tasks: Any, reports: Any, policy: Any, benchmark: Any, seed: int, threads: int,
            kwargs: dict[str, Any]) -> None:
    """Evaluate the (index, split) tasks until a None. Errors go to the parent as text: a worker's
    exception object (a UserError with its context) need not pickle."""
    torch.set_num_threads(threads)
    for index, split in iter(tasks.get, None):
        try:
            seed_everything(seed)
            aggregate, records = evaluate(policy, benchmark, split, bar=_ReportBar(reports, index), **kwargs)
            reports.put(("done", index, aggregate, records))
        except Exception as exc:
            text = str(exc) if isinstance(exc, UserError) else f"{type(exc).__name__}: {exc}"
            reports.put(("error", index, text))
            return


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
