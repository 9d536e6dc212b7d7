"""Auxiliary tasks (config group ``aux``, multi-select): CPC|A, PBL, GID, ADP and path progress.

Select any subset, ``aux=[cpca,pbl,gid,adp]``; each option's fields are overridable
(``aux.cpca.loss_factor=0.1``). Defaults are the thesis's (appendix B). Ye et al.'s ObjectNav values
are offered as separate options, ``aux=[cpca_ye,pbl_ye,gid_ye,adp_ye]``: an option is a composable
name with no YAML, so it works wherever the thesis options do, can be mixed with them, and shows in
``vln plugins``; the option's name is also the task's name in logs (``aux/cpca_ye``).

This module only registers: the models live in the sibling modules and are imported by the
factories, so ``vln --help`` never imports torch. The trainer side is
``vln.plugins.auxtasks.objective``, the policy side ``vln.plugins.auxtasks.fusion``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from vln import hookimpl

# Ye et al.'s ObjectNav weight on the fusion entropy bonus (their AUX_TASKS.entropy_coef). The
# thesis's appendix B lists none and its fusion is Ye's, so Ye's value is the default.
DEFAULT_FUSION_ENTROPY_COEF = 0.075


def fusion_entropy_coef(cfg: Any) -> float:
    """The entropy-bonus weight of ``aux_fusion=attention``, from the run config's top-level
    ``aux_fusion_entropy_coef`` (default ``DEFAULT_FUSION_ENTROPY_COEF``)."""
    value = cfg.get("aux_fusion_entropy_coef")
    return DEFAULT_FUSION_ENTROPY_COEF if value is None else float(value)


@dataclass
class CPCAConfig:
    """k-step action-conditioned contrastive prediction; hidden_size is the discriminator's."""

    loss_factor: float = 0.5
    num_steps: int = 4
    subsample_rate: float = 0.2
    dropout: float = 0.0
    hidden_size: int = 32
    action_embed_size: int = 4


@dataclass
class PBLConfig:
    """Forward (belief -> future frame) and reverse (frame -> belief) latent prediction."""

    loss_factor: float = 0.2
    num_steps: int = 4
    subsample_rate: float = 0.15
    hidden_size: int = 32
    action_embed_size: int = 4


@dataclass
class GIDConfig:
    """Decode the k actions between two frames; hidden_size is the trajectory GRU's."""

    loss_factor: float = 0.2
    num_steps: int = 4
    subsample_rate: float = 0.2
    hidden_size: int = 32
    action_embed_size: int = 4


@dataclass
class ADPConfig:
    """Predict the histogram of the next k actions."""

    loss_factor: float = 0.2
    num_steps: int = 4
    subsample_rate: float = 0.2
    hidden_size: int = 32


@dataclass
class ProgressConfig:
    """Regress remaining / initial geodesic distance from the belief, every step (no window).

    loss_factor 0.2 gives it ADP's weight, the task it replaces in the thesis's follow-up row; the
    rate is 1.0 because the head is a single small MLP on h_t, so there is no k-step unroll to save,
    and every step's target is distinct information.
    """

    loss_factor: float = 0.2
    subsample_rate: float = 1.0
    hidden_size: int = 32


@dataclass
class CPCAYeConfig(CPCAConfig):
    loss_factor: float = 0.05


@dataclass
class PBLYeConfig(PBLConfig):
    loss_factor: float = 0.15
    num_steps: int = 8
    subsample_rate: float = 0.2


@dataclass
class GIDYeConfig(GIDConfig):
    loss_factor: float = 0.1


@dataclass
class ADPYeConfig(ADPConfig):
    loss_factor: float = 0.25
    num_steps: int = 6


def _lazy(module: str) -> Callable[..., Any]:
    def factory(cfg: Any, **context: Any) -> Any:
        return importlib.import_module(f"vln.plugins.auxtasks.{module}").factory(cfg, **context)

    factory.__name__ = f"{module}_factory"
    return factory


@hookimpl
def register_aux_tasks(register):
    register("cpca", _lazy("cpca"), CPCAConfig)
    register("pbl", _lazy("pbl"), PBLConfig)
    register("gid", _lazy("gid"), GIDConfig)
    register("adp", _lazy("adp"), ADPConfig)
    register("progress", _lazy("progress"), ProgressConfig)
    register("cpca_ye", _lazy("cpca"), CPCAYeConfig)
    register("pbl_ye", _lazy("pbl"), PBLYeConfig)
    register("gid_ye", _lazy("gid"), GIDYeConfig)
    register("adp_ye", _lazy("adp"), ADPYeConfig)
