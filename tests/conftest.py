from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# The property tests draw the same examples on every run, so that a run's verdict repeats (CI
# included); HYPOTHESIS_PROFILE=explore draws new ones, to hunt for cases they have not met.
settings.register_profile("repeatable", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
sys.path.insert(0, str(Path(__file__).parent))  # toy_plugin for VLN_PLUGINS


@pytest.fixture
def toy(monkeypatch):
    """Register the corridor toy plugin in-process and for subprocesses (VLN_PLUGINS)."""
    from vln import plugin_manager

    monkeypatch.setenv("VLN_PLUGINS", "toy_plugin")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent),
                                                      os.environ.get("PYTHONPATH", "")]))
    import toy_plugin

    if plugin_manager.plugin_manager().get_plugin("toy_plugin") is None:
        plugin_manager.register_plugin(toy_plugin, "toy_plugin", distribution="VLN_PLUGINS")
    yield toy_plugin


@pytest.fixture
def vln_cli(tmp_path):
    """Run the real `vln` command in a subprocess from tmp_path; returns CompletedProcess."""

    def run(*args: str, env: dict[str, str] | None = None, cwd: Path | None = None):
        full_env = {**os.environ, "WANDB_MODE": "disabled", "VLN_DATA_DIR": str(tmp_path / "data"),
                    "VLN_CACHE_DIR": str(tmp_path / "cache"), **(env or {})}
        return subprocess.run([sys.executable, "-m", "vln.cli", *args], cwd=cwd or tmp_path, env=full_env,
                              capture_output=True, text=True, timeout=600)

    return run
