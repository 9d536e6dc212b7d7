import json
import subprocess
import sys
import types

import pytest

from vln import hookimpl, plugin_manager
from vln.errors import UserError
from vln.plugin_manager import _allowed


def test_builtins_come_through_the_entry_point_group():
    from importlib import metadata

    groups = {ep.name: ep.value for ep in metadata.entry_points(group="vln") if ep.dist.name == "vln"}
    assert {"loggers", "encoders", "policies", "trainers", "auxtasks"} <= set(groups)
    registry = plugin_manager.load()
    assert registry.get("loggers", "local").distribution == "vln"


@pytest.mark.parametrize(
    ("env", "dist", "allowed"),
    [
        ({}, "vln-bow-encoder", True),
        ({"VLN_LOAD_PLUGINS": ""}, "vln-bow-encoder", False),
        ({"VLN_LOAD_PLUGINS": "vln-bow-encoder"}, "vln-bow-encoder", True),
        ({"VLN_LOAD_PLUGINS": "other"}, "vln-bow-encoder", False),
        ({"VLN_DISABLE_PLUGIN_AUTOLOAD": "1"}, "vln-bow-encoder", False),
        ({"VLN_DISABLE_PLUGIN_AUTOLOAD": "1", "VLN_LOAD_PLUGINS": "vln-bow-encoder"}, "vln-bow-encoder",
         True),
        ({"VLN_LOAD_PLUGINS": "", "VLN_DISABLE_PLUGIN_AUTOLOAD": "1"}, "vln", True),
    ],
)
def test_allow_list_and_autoload_switch(monkeypatch, env, dist, allowed):
    monkeypatch.delenv("VLN_LOAD_PLUGINS", raising=False)
    monkeypatch.delenv("VLN_DISABLE_PLUGIN_AUTOLOAD", raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert _allowed(dist) is allowed


def test_misspelled_hook_fails_loudly():
    plugin = types.ModuleType("typo_plugin")

    @hookimpl
    def register_encoderz(register):
        register("x", None)

    plugin.register_encoderz = register_encoderz
    with pytest.raises(UserError, match="register_encoderz"):
        plugin_manager.register_plugin(plugin, "typo_plugin")
    assert plugin_manager.plugin_manager().get_plugin("typo_plugin") is None


def test_every_hook_registers_a_component_with_its_config_in_the_config_store():
    from hydra.core.config_store import ConfigStore

    from vln.registry import KINDS

    plugin = types.ModuleType("every_hook")
    for kind in KINDS:
        def impl(register, _kind=kind):
            register(f"probe_{_kind}", lambda cfg, **ctx: ctx)

        setattr(plugin, f"register_{kind}", hookimpl(impl))
    plugin_manager.register_plugin(plugin, "every_hook", distribution="probe-dist")
    try:
        registry = plugin_manager.load()
        repo = ConfigStore.instance().repo
        for kind, group in KINDS.items():
            component = registry.get(kind, f"probe_{kind}")
            assert component.distribution == "probe-dist"
            assert f"probe_{kind}.yaml" in repo[group]
    finally:
        plugin_manager.unregister_plugin("every_hook")


def test_duplicate_across_distributions_names_both():
    plugin = types.ModuleType("dup")

    @hookimpl
    def register_loggers(register):
        register("local", lambda cfg, **_: None)

    plugin.register_loggers = register_loggers
    plugin_manager.register_plugin(plugin, "dup", distribution="vln-dup")
    try:
        with pytest.raises(UserError, match="logger 'local' is registered twice: by vln and by vln-dup"):
            plugin_manager.load()
    finally:
        plugin_manager.unregister_plugin("dup")


def test_help_and_plugins_do_not_import_torch_or_transformers():
    code = ("import sys, io, contextlib; from vln import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
            "    cli.main(['--help']); cli.main(['plugins', '--json'])\n"
            "rows = __import__('json').loads(out.getvalue()[out.getvalue().index('[\\n'):])\n"
            "assert rows and 'torch' not in sys.modules and 'transformers' not in sys.modules, "
            "[m for m in sys.modules if m.startswith(('torch', 'transformers'))][:3]\n"
            "print(len(rows))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert int(result.stdout.strip()) > 0


def test_plugins_json_lists_name_kind_distribution_version(vln_cli):
    result = vln_cli("plugins", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert {"name": "local", "kind": "logger", "distribution": "vln", "version": "0.1.0"} in rows
