"""Loads plugins through the ``vln`` entry-point group and fills the registry and ConfigStore.

Built-ins are entry points of the ``vln`` distribution itself and come through the same path as
third-party packages. ``VLN_LOAD_PLUGINS`` (comma-separated distribution names; empty = none)
restricts which third-party distributions load; ``VLN_DISABLE_PLUGIN_AUTOLOAD=1`` loads none of
them unless named in ``VLN_LOAD_PLUGINS``. ``VLN_PLUGINS`` (comma-separated module names, like
pytest's ``PYTEST_PLUGINS``) registers modules that are not installed packages — it reaches Hydra
launcher workers through the environment. Loading is idempotent so Hydra launcher workers can call
``load()`` again.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from importlib import metadata
from types import ModuleType
from typing import Any

import pluggy

from vln import hookspecs
from vln.errors import UserError
from vln.registry import KINDS, MULTI_SELECT, Registry

BUILTIN_DISTRIBUTION = "vln"
ENTRY_POINT_GROUP = "vln"

_pm: pluggy.PluginManager | None = None
_registry: Registry | None = None
_distributions: dict[str, tuple[str, str]] = {}  # plugin name -> (distribution, version)


def _allowed(distribution: str) -> bool:
    if distribution == BUILTIN_DISTRIBUTION:
        return True
    allow = os.environ.get("VLN_LOAD_PLUGINS")
    names = {n.strip() for n in allow.split(",") if n.strip()} if allow is not None else None
    if os.environ.get("VLN_DISABLE_PLUGIN_AUTOLOAD", "").lower() in {"1", "true", "yes"}:
        return names is not None and distribution in names
    return names is None or distribution in names


def plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager, with every allowed entry point loaded."""
    global _pm
    if _pm is None:
        pm = pluggy.PluginManager("vln")
        pm.add_hookspecs(hookspecs)
        for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
            dist = ep.dist.name if ep.dist is not None else "unknown"
            if not _allowed(dist):
                continue
            plugin_name = f"{dist}:{ep.name}"
            if pm.get_plugin(plugin_name) is not None:
                continue
            try:
                module = ep.load()
            except Exception as exc:  # a broken third-party plugin must say which one it is
                raise UserError(f"plugin {plugin_name} ({ep.value}) failed to import: {exc}") from exc
            pm.register(module, name=plugin_name)
            _distributions[plugin_name] = (dist, ep.dist.version if ep.dist is not None else "")
        for module_name in filter(None, (m.strip() for m in os.environ.get("VLN_PLUGINS", "").split(","))):
            if pm.get_plugin(module_name) is None:
                try:
                    pm.register(importlib.import_module(module_name), name=module_name)
                except ImportError as exc:
                    raise UserError(f"VLN_PLUGINS: cannot import {module_name}: {exc}") from exc
                _distributions[module_name] = ("VLN_PLUGINS", "")
        _check_pending(pm)
        _pm = pm
    return _pm


def _check_pending(pm: pluggy.PluginManager) -> None:
    """A misspelled hook name would otherwise be ignored silently."""
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        raise UserError(f"plugin {exc.plugin!r}: {exc}") from None


def register_plugin(plugin: ModuleType | object, name: str, distribution: str = "local",
                    version: str = "") -> None:
    """Register an in-process plugin (tests, notebooks) and rebuild the registry."""
    pm = plugin_manager()
    pm.register(plugin, name=name)
    try:
        _check_pending(pm)
    except UserError:
        pm.unregister(plugin)
        raise
    _distributions[name] = (distribution, version)
    reset_registry()


def unregister_plugin(name: str) -> None:
    pm = plugin_manager()
    plugin = pm.get_plugin(name)
    if plugin is not None:
        pm.unregister(plugin)
    _distributions.pop(name, None)
    reset_registry()


def reset_registry() -> None:
    global _registry
    _registry = None


def load() -> Registry:
    """The registry of every loaded component; also stores their configs in Hydra's ConfigStore."""
    global _registry
    if _registry is None:
        pm = plugin_manager()
        registry = Registry()
        for kind in KINDS:
            hook = getattr(pm.hook, f"register_{kind}")
            for impl in hook.get_hookimpls():
                dist, version = _distributions.get(impl.plugin_name, (impl.plugin_name, ""))

                def register(name: str, factory: Any, config: type | None = None, *,
                             _kind: str = kind, _dist: str = dist, _version: str = version) -> None:
                    registry.add(_kind, name, factory, config, _dist, _version)

                impl.function(register=register)
        _store_configs(registry)
        _registry = registry
    return _registry


def _store_configs(registry: Registry) -> None:
    """Each component's dataclass becomes option ``<group>=<name>``, with a ``name`` field added."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for component in registry:
        node = dataclasses.make_dataclass(
            component.config.__name__,
            [("name", str, dataclasses.field(default=component.name))],
            bases=(component.config,),
        )
        group = component.group
        package = f"{group}.{component.name}" if group in MULTI_SELECT else group
        cs.store(group=group, name=component.name, node=node, package=package,
                 provider=component.distribution)
