"""Every option of every config group composes (lightning-hydra-template's habit), aux in pairs too."""

import itertools

import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra

from vln import plugin_manager
from vln.registry import KINDS, MULTI_SELECT

GROUPS = list(KINDS.values())


def _options(group: str) -> list[str]:
    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        return sorted(GlobalHydra.instance().config_loader().get_group_options(group))


def _compose(overrides: list[str]):
    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        return compose("config", overrides=overrides)


def test_default_config_composes_with_every_group():
    cfg = _compose([])
    for group in ("env", "policy", "trainer"):
        assert cfg[group].name
    assert not cfg.get("aux") and list(cfg.logger) == ["local"]


@pytest.mark.parametrize("group", GROUPS)
def test_every_option_composes_alone(group):
    options = _options(group)
    assert options, f"group {group} has no options"
    for option in options:
        value = f"[{option}]" if group in MULTI_SELECT else option
        cfg = _compose([f"{group}={value}"])
        node = cfg[group][option] if group in MULTI_SELECT else cfg[group]
        assert node is not None


def test_aux_options_compose_in_pairs_under_their_own_keys():
    options = _options("aux")
    for a, b in itertools.combinations(options, 2):
        cfg = _compose([f"aux=[{a},{b}]"])
        assert set(cfg.aux) == {a, b} and cfg.aux[a].name == a and cfg.aux[b].name == b
    assert not _compose(["aux=[]"]).get("aux")


def test_every_experiment_composes():
    for option in _options("experiment"):
        cfg = _compose([f"experiment={option}"])
        assert cfg.env.name
