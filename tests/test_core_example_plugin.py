"""The example third-party package, installed for real into a venv, is found and runs."""

import json
import site
import subprocess
import sys
import venv
from pathlib import Path

import pytest
from conftest import ROOT

EXAMPLE = ROOT / "examples" / "vln-bow-encoder"


@pytest.fixture(scope="module")
def plugin_python(tmp_path_factory):
    """A venv that sees this environment's packages (vln, setuptools) plus the installed example.

    A venv made from inside a venv is based on the interpreter under both, so
    ``system_site_packages`` would show that interpreter's packages, not this environment's: its
    site dirs are added by a ``.pth`` file instead (``addsitedir`` also runs their editable-install
    hooks, which is how vln itself is found).
    """
    env_dir = tmp_path_factory.mktemp("venv")
    venv.create(env_dir, with_pip=False)
    python = env_dir / "bin" / "python"
    purelib = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             check=True, capture_output=True, text=True).stdout.strip()
    Path(purelib, "outer_environment.pth").write_text(
        "".join(f"import site; site.addsitedir({d!r})\n" for d in site.getsitepackages()))
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
                    "--no-build-isolation", "-q", str(EXAMPLE)], check=True, capture_output=True)
    return python


def _vln(python: Path, *args: str, cwd: Path, env: dict | None = None):
    import os

    full = {**os.environ, "WANDB_MODE": "disabled", **(env or {})}
    full.pop("VLN_PLUGINS", None)
    return subprocess.run([str(python), "-m", "vln.cli", *args], cwd=cwd, capture_output=True, text=True,
                          env=full, timeout=600)


def test_vln_plugins_lists_the_installed_package(plugin_python, tmp_path):
    result = _vln(plugin_python, "plugins", "--json", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)
    assert {"name": "bow", "kind": "encoder", "distribution": "vln-bow-encoder", "version": "0.1.0"} in rows


def test_allow_list_excludes_it(plugin_python, tmp_path):
    for env in ({"VLN_LOAD_PLUGINS": ""}, {"VLN_DISABLE_PLUGIN_AUTOLOAD": "1"}):
        rows = json.loads(_vln(plugin_python, "plugins", "--json", cwd=tmp_path, env=env).stdout)
        assert not any(r["name"] == "bow" for r in rows)
        assert any(r["distribution"] == "vln" for r in rows)  # built-ins always load


def test_vln_run_composes_and_runs_it(plugin_python, tmp_path):
    result = _vln(plugin_python, "run", "encoder=bow", "encoder.embedding_size=16", *_tiny_run(),
                  "hydra.run.dir=out", cwd=tmp_path, env={"VLN_DATA_DIR": str(tmp_path / "data")})
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert results["status"] == "ok" and results["choices"]["encoder"] == "bow"
    config = (tmp_path / "out" / ".hydra" / "config.yaml").read_text()
    assert "embedding_size: 16" in config


def _tiny_run() -> list[str]:
    from test_core_e2e import TINY

    return TINY
