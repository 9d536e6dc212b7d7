"""Synthetic rollouts for the aux-task tests: an agent on a ring of places, whose belief and visual
embedding are fixed functions of its place, so what each task should predict is learnable."""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from omegaconf import OmegaConf

from vln.plugins import auxtasks

CONFIGS = {"cpca": auxtasks.CPCAConfig, "pbl": auxtasks.PBLConfig, "gid": auxtasks.GIDConfig,
           "adp": auxtasks.ADPConfig, "progress": auxtasks.ProgressConfig}
PLACES = 6
MOVES = torch.tensor([0, 1, -1, 2])  # action -> change of place


def ring_rollout(steps: int = 24, batch: int = 8, belief: int = 16, visual: int = 12,
                 seed: int = 0, episode_starts: tuple[int, ...] = ()) -> dict[str, Any]:
    g = torch.Generator().manual_seed(seed)
    actions = torch.randint(0, len(MOVES), (steps, batch), generator=g)
    place = torch.zeros(steps, batch, dtype=torch.long)
    place[0] = torch.randint(0, PLACES, (batch,), generator=g)
    for t in range(1, steps):
        place[t] = (place[t - 1] + MOVES[actions[t - 1]]) % PLACES
    not_done = torch.ones(steps, batch, dtype=torch.bool)
    not_done[0] = False
    for t in episode_starts:
        not_done[t] = False
    return {
        "beliefs": torch.randn(PLACES, belief, generator=g)[place],
        "visual": torch.randn(PLACES, visual, generator=g)[place],
        "actions": actions,
        "not_done": not_done,
        "valid": torch.ones(steps, batch, dtype=torch.bool),
        "extras": {"progress_target": place.float() / PLACES},
    }


def build(name: str, *, belief: int = 16, visual: int = 12, **overrides: Any) -> Any:
    cfg = OmegaConf.create({**dataclasses.asdict(CONFIGS[name]()), "name": name, **overrides})
    module = __import__(f"vln.plugins.auxtasks.{name}", fromlist=["factory"])
    return module.factory(cfg, belief_size=belief, visual_size=visual, num_actions=len(MOVES))


def loss_of(task: Any, data: dict[str, Any], seed: int = 0) -> tuple[torch.Tensor, dict[str, float]]:
    extras = {**data["extras"], "generator": torch.Generator().manual_seed(seed)}
    return task.loss(data["beliefs"], data["visual"], data["actions"], data["not_done"], data["valid"],
                     extras)


def perturb(data: dict[str, Any], where: tuple[Any, ...], *,
            actions_too: tuple[Any, ...] = ()) -> dict[str, Any]:
    """A copy of ``data`` with beliefs and visual changed at ``where`` and actions at ``actions_too``."""
    out = {key: (value.clone() if isinstance(value, torch.Tensor) else value) for key, value in data.items()}
    out["extras"] = {key: value.clone() for key, value in data["extras"].items()}
    out["beliefs"][where] += 5.0
    out["visual"][where] -= 5.0
    if actions_too:
        out["actions"][actions_too] = (out["actions"][actions_too] + 1) % len(MOVES)
    return out


def one_thread() -> Any:
    """Generator for a fixture: this machine's 2 cores are shared, and tiny models run ~30x slower
    with two contending torch threads than with one."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def loss_value(task: Any, data: dict[str, Any], seed: int = 0) -> tuple[float, dict[str, float]]:
    with torch.no_grad():
        loss, logs = loss_of(task, data, seed)
    return float(loss), logs
