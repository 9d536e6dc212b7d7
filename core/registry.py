"""Kind -> name -> component, filled by the plugin hooks; the one place a name is resolved."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from vln.errors import UserError

# kind (hook suffix) -> Hydra config group
KINDS: dict[str, str] = {
    "envs": "env",
    "instruction_encoders": "encoder",
    "visual_encoders": "visual",
    "policies": "policy",
    "aux_tasks": "aux",
    "trainers": "trainer",
    "loggers": "logger",
}
GROUP_TO_KIND = {group: kind for kind, group in KINDS.items()}
# Groups where several options are selected at once, each composed under its own key.
MULTI_SELECT = {"aux", "logger"}


@dataclass(frozen=True)
class Component:
    kind: str
    name: str
    factory: Callable[..., Any]
    config: type
    distribution: str
    version: str

    @property
    def group(self) -> str:
        return KINDS[self.kind]

    def build(self, cfg: Any, **context: Any) -> Any:
        return self.factory(cfg, **context)


class Registry:
    def __init__(self) -> None:
        self._components: dict[str, dict[str, Component]] = {kind: {} for kind in KINDS}

    def add(self, kind: str, name: str, factory: Callable[..., Any], config: type | None,
            distribution: str, version: str) -> Component:
        if config is not None and not dataclasses.is_dataclass(config):
            raise UserError(f"{distribution}: config of {KINDS[kind]} '{name}' must be a dataclass, "
                            f"got {config!r}")
        existing = self._components[kind].get(name)
        if existing is not None:
            raise UserError(f"{KINDS[kind]} '{name}' is registered twice: by {existing.distribution} "
                            f"and by {distribution}")
        component = Component(kind, name, factory, config or _empty_config(name), distribution, version)
        self._components[kind][name] = component
        return component

    def get(self, kind: str, name: str) -> Component:
        try:
            return self._components[kind][name]
        except KeyError:
            known = ", ".join(sorted(self._components[kind])) or "none"
            raise UserError(f"unknown {KINDS[kind]} '{name}'; available: {known}") from None

    def names(self, kind: str) -> list[str]:
        return sorted(self._components[kind])

    def __iter__(self) -> Iterator[Component]:
        for kind in KINDS:
            yield from self._components[kind].values()


def _empty_config(name: str) -> type:
    return dataclasses.make_dataclass(f"{name.title()}Config", [])
