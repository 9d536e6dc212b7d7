"""The plugin surface: one hook per kind of component, each handed a ``register`` callback.

A plugin module implements any of these with ``@vln.hookimpl`` and calls
``register(name, factory, config)`` once per component. ``factory`` is called only when a run
needs the component, so plugin modules keep torch and transformers imports inside factories and
``vln --help`` / ``vln plugins`` stay fast. ``config`` is a dataclass whose fields become the
Hydra config group option ``<group>=<name>``.
"""

from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("vln")
hookimpl = pluggy.HookimplMarker("vln")


@hookspec
def register_envs(register):
    """Register environments (benchmarks): ``register(name, factory, config)``."""


@hookspec
def register_instruction_encoders(register):
    """Register instruction encoders (config group ``encoder``)."""


@hookspec
def register_visual_encoders(register):
    """Register visual encoders (config group ``visual``)."""


@hookspec
def register_policies(register):
    """Register policies (config group ``policy``)."""


@hookspec
def register_aux_tasks(register):
    """Register auxiliary tasks (multi-select config group ``aux``)."""


@hookspec
def register_trainers(register):
    """Register trainers (config group ``trainer``)."""


@hookspec
def register_loggers(register):
    """Register loggers (multi-select config group ``logger``)."""
