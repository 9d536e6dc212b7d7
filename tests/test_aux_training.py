"""The aux tasks inside a real run: composed with `aux=[...]`, trained by the default trainer with
CMA in both fusion modes, and logged under the metric-key convention `vln plot` reads."""

from __future__ import annotations

import json

import agents_tiny
import pytest
from aux_helpers import one_thread

from vln import plugin_manager

TASKS = ["cpca", "pbl", "gid", "adp", "progress"]
TINY = ["env=tinynav", "encoder=tinywords", "visual=tinyvision", "logger=[local]", "policy=cma",
        "trainer.iterations=1", "trainer.update_size=8", "trainer.epochs=1", "trainer.batch_size=4",
        "eval.max_episodes=1", f"aux=[{','.join(TASKS)}]"]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    yield from one_thread()


@pytest.fixture
def tiny_plugin():
    if plugin_manager.plugin_manager().get_plugin("agents_tiny") is None:
        plugin_manager.register_plugin(agents_tiny, "agents_tiny")
    yield
    plugin_manager.unregister_plugin("agents_tiny")


@pytest.mark.parametrize("fusion", ["attention", "shared"])
def test_cma_trains_with_every_aux_task_and_logs_each_every_update(tiny_plugin, tmp_path, fusion):
    from hydra import compose, initialize_config_module

    from vln.experiment import run

    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, f"aux_fusion={fusion}"])
    assert run(cfg, tmp_path)["status"] == "ok"
    updates = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()
               if "loss/total" in line]
    assert len(updates) == 2  # 8 episodes / batch 4, one epoch
    for record in updates:
        assert all(f"aux/{task}" in record for task in TASKS)
        assert "aux/adp/marginal_kl" in record
        assert ("fusion/entropy" in record) == (fusion == "attention")
        # CMA's progress monitor (on by default, its weight 1) is the third term
        parts = record["loss/task"] + record["loss/progress_monitor"] + record["loss/aux"]
        assert record["loss/total"] == pytest.approx(parts, rel=1e-4)
