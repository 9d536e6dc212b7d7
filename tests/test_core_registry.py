import dataclasses

import pytest

from vln.errors import UserError
from vln.registry import Registry


@dataclasses.dataclass
class Cfg:
    size: int = 3


def test_unknown_name_lists_the_known_ones():
    registry = Registry()
    registry.add("instruction_encoders", "lstm", lambda cfg: cfg, Cfg, "vln", "0.1")
    registry.add("instruction_encoders", "bert", lambda cfg: cfg, Cfg, "vln", "0.1")
    with pytest.raises(UserError, match=r"unknown encoder 'nope'; available: bert, lstm"):
        registry.get("instruction_encoders", "nope")


def test_duplicate_name_names_both_distributions():
    registry = Registry()
    registry.add("aux_tasks", "cpca", lambda cfg: cfg, Cfg, "vln", "0.1")
    with pytest.raises(UserError, match=r"aux 'cpca' is registered twice: by vln and by vln-extra"):
        registry.add("aux_tasks", "cpca", lambda cfg: cfg, Cfg, "vln-extra", "1.0")


def test_config_must_be_a_dataclass():
    with pytest.raises(UserError, match="must be a dataclass"):
        Registry().add("policies", "p", lambda cfg: cfg, dict, "x", "1")


def test_build_passes_config_and_context():
    registry = Registry()
    registry.add("policies", "p", lambda cfg, **ctx: (cfg, ctx), Cfg, "x", "1")
    assert registry.get("policies", "p").build("c", benchmark=1) == ("c", {"benchmark": 1})
