"""Built-in policies. Config dataclasses live here (torch-free); models import torch lazily."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from vln import hookimpl

# --- VLN-CE policies: configs (seq2seq, cma, stop, random, oracle) ---
# Sizes are CPU-sized defaults that train the default `vln run` in minutes; VLN-CE's are in the
# comments (hidden 512, instruction LSTM 128, RGB 256 / depth 128).


@dataclass
class Seq2SeqConfig:
    hidden_size: int = 256  # GRU state = belief (VLN-CE 512)
    instruction_hidden_size: int = 128  # LSTM over the encoder's tokens, last state (VLN-CE 128)
    visual_size: int = 64  # linear embedding of each modality's pooled feature
    use_prev_action: bool = False  # VLN-CE's SEQ2SEQ.use_prev_action
    prev_action_size: int = 32
    progress_monitor: bool = False  # tanh(linear(belief)) regressed to the fraction travelled
    progress_monitor_alpha: float = 1.0
    ablate_instruction: bool = False  # zero the instruction (the "does language matter" control)
    # Environmental dropout as CMA's (below). Off: Seq2Seq sees only the pooled visual vector, and
    # losing 0.4 of it took val_unseen SR from 0.153 to 0.107 (seed 0; docs/agents.md).
    visual_dropout: float = 0.0


@dataclass
class CMAConfig:
    hidden_size: int = 256  # both GRUs (VLN-CE 512)
    instruction_hidden_size: int = 64  # per direction of the instruction BiLSTM (VLN-CE 128)
    visual_size: int = 64  # per modality, pooled embedding and attended values
    prev_action_size: int = 32
    # VLN-CE's progress monitor (CMA+PM; off in VLN-CE's defaults): tanh(linear(belief)) regressed
    # to the fraction of the route travelled. On by default because on the embedded benchmark the
    # agent walks less with it and SR >= 0.40 holds at every seed (README, "The default run on this
    # machine"); the thesis rows turn it off (conf/thesis/cma.yaml), as RxR-Habitat's CMA has none.
    progress_monitor: bool = True
    progress_monitor_alpha: float = 1.0
    ablate_instruction: bool = False
    # Environmental dropout (Tan et al. 2019): while training, each episode loses the same share of
    # visual feature channels at every step, so it looks like a house not seen before. VLN-CE's
    # CMA has none (0.0, as the thesis rows set). On the embedded benchmark 0.4 gave val_unseen
    # SR 0.200 against 0.182 and nDTW 0.492 against 0.476 (means of seeds 0-3; docs/agents.md).
    visual_dropout: float = 0.4
    # Not VLN-CE's: a head that sees which room type each part of the frame shows and which type the
    # goal's room is (room_head.py), learnt from the rooms benchmark's training labels; its per-cell
    # product is a policy input. null: on where the benchmark gives room labels (env=rooms).
    room_head: bool | None = None
    # With the room head: the first GRU's state also picks out the words of the next room on the
    # way, learnt from the training split's ``next_type`` label, and the per-cell chance that the
    # frame shows it is an input. null: with the room head.
    next_room: bool | None = None
    # With the room head: words pooled by a query of their own name which way the route's first
    # leg lies from the start (ahead, left, right, behind), learnt from the training split's
    # ``first_turn`` label; its four chances are an input of both GRUs. null: with the room head.
    first_turn: bool | None = None
    # With the room head: words pooled by a query of their own describe the goal's object, and the
    # per-cell chance that the frame shows it, learnt from the training split's ``goal_object``
    # share label, is an input of both GRUs: how near the goal is, once in its room. Off by
    # default: with trainer.p=0.25 it gives the best agent measured, in 17.2 min rather than under 15
    # (docs/agents.md, "The goal's object").
    goal_object: bool = False
    # Not VLN-CE's: the previous action's embedding tells a MOVE_FORWARD that was blocked from one
    # that walked (the env's ``blocked`` observation, a bump sensor). Without it the agent cannot
    # see a door jamb that holds it by the shoulder, and walks into it to the step limit.
    bump_sensor: bool = True


@dataclass
class StopConfig:
    pass


@dataclass
class RandomConfig:
    probs: list[float] = field(default_factory=list)  # empty = uniform; VLN-CE: [0.02, 0.68, 0.15, 0.15]
    seed: int = 0


@dataclass
class OracleConfig:
    pass


def _vln_policy(module: str, name: str) -> Callable[..., Any]:
    def factory(cfg: Any, **context: Any) -> Any:
        from vln.errors import UserError

        if module in ("seq2seq", "cma"):
            for needed in ("instruction_encoder", "visual_encoder"):
                if context.get(needed) is None:
                    raise UserError(f"policy={name} needs an {needed.replace('_', ' ')} "
                                    f"(set {'encoder' if needed.startswith('instr') else 'visual'}=...)")
        return getattr(importlib.import_module(f"vln.plugins.policies.{module}"), name)(cfg, **context)

    factory.__name__ = f"{module}_{name}"
    return factory


# --- blocks world: configs (misra, oracle_planner); sizes are Misra et al.'s ---


@dataclass
class MisraConfig:
    word_dim: int = 150
    text_hidden: int = 250  # LSTM; its hidden states are averaged
    image_hidden: int = 200  # CNN output (the visual embedding aux tasks see)
    direction_dim: int = 24  # previous-action embedding: direction ...
    block_dim: int = 32  # ... and block
    hidden: int = 120  # W1 output (the belief aux tasks see)
    head: str = "factored"  # factored: pi(b, d) = p_b * p_d; q: 81 Q-values (trainer=dqn)
    min_count: int = 1  # vocabulary: training-split words seen at least this often


@dataclass
class OraclePlannerConfig:
    word_dim: int = 150
    text_hidden: int = 250
    image_hidden: int = 200
    direction_dim: int = 24
    block_dim: int = 32
    hidden: int = 120
    min_count: int = 1


def _blocks_policy(name: str) -> Callable[..., Any]:
    def factory(cfg: Any, **context: Any) -> Any:
        return getattr(importlib.import_module("vln.plugins.policies.misra"), name)(cfg, **context)

    factory.__name__ = f"misra_{name}"
    return factory


@hookimpl
def register_policies(register):
    # --- VLN-CE policies (seq2seq, cma, stop, random, oracle) ---
    register("seq2seq", _vln_policy("seq2seq", "factory"), Seq2SeqConfig)
    register("cma", _vln_policy("cma", "factory"), CMAConfig)
    register("stop", _vln_policy("baselines", "stop_factory"), StopConfig)
    register("random", _vln_policy("baselines", "random_factory"), RandomConfig)
    register("oracle", _vln_policy("baselines", "oracle_factory"), OracleConfig)
    # --- blocks world (misra) ---
    register("misra", _blocks_policy("factory"), MisraConfig)
    register("oracle_planner", _blocks_policy("oracle_planner_factory"), OraclePlannerConfig)
