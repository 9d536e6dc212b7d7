"""The agents inside ``vln.experiment.run``: composed from the config groups, trained, evaluated."""

from __future__ import annotations

import json

import agents_tiny
import pytest
from agents_tiny import one_thread

from vln import plugin_manager

single_thread = pytest.fixture(autouse=True)(one_thread)

TINY = ["env=tinynav", "encoder=tinywords", "visual=tinyvision", "logger=[local]", "trainer.num_envs=2",
        "trainer.iterations=2", "trainer.update_size=16", "trainer.epochs=2", "trainer.batch_size=4",
        "eval.num_envs=2"]


@pytest.fixture
def tiny_plugin():
    if plugin_manager.plugin_manager().get_plugin("agents_tiny") is None:
        plugin_manager.register_plugin(agents_tiny, "agents_tiny")
    yield
    plugin_manager.unregister_plugin("agents_tiny")


def _compose(overrides):
    from hydra import compose, initialize_config_module

    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        return compose("config", overrides=overrides)


@pytest.mark.parametrize("policy", ["cma", "seq2seq"])
def test_the_default_trainer_runs_inside_an_experiment(tiny_plugin, tmp_path, policy):
    from vln.experiment import run

    cfg = _compose([*TINY, f"policy={policy}", "policy.hidden_size=32"])
    assert cfg.trainer.name == "dagger"  # the default trainer, with async collection envs
    record = run(cfg, tmp_path)
    assert record["status"] == "ok" and set(record["splits"]["val"]) == {"sr", "ne", "pl"}
    metrics = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    losses = [m["loss/task"] for m in metrics if "loss/task" in m]
    assert len(losses) == 2 * (4 + 8)  # 2 epochs of 16 then 32 aggregated episodes, batches of 4
    assert [m["dagger/beta"] for m in metrics if "dagger/beta" in m] == [1.0, 0.5]
    episodes = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [e["episode_id"] for e in episodes] == [f"v{i}" for i in range(12)]
    predictions = (tmp_path / "predictions_val.jsonl").read_text().splitlines()
    assert {json.loads(x)["instruction_id"] for x in predictions} == {1000 + i for i in range(12)}


@pytest.mark.parametrize("policy", ["stop", "random", "oracle"])
def test_baselines_evaluate_without_training(tiny_plugin, tmp_path, policy):
    from vln.experiment import run

    record = run(_compose([*TINY, f"policy={policy}", "train=false"]), tmp_path)
    sr = record["splits"]["val"]["sr"]
    assert sr == 1.0 if policy == "oracle" else sr < 0.2


def test_the_stop_bias_reaches_the_run_s_evaluation(tiny_plugin, tmp_path):
    from vln.experiment import run

    steps = {}
    for bias in (0, 100):
        out = tmp_path / str(bias)
        run(_compose([*TINY, "policy=random", "train=false", f"eval.stop_bias={bias}"]), out)
        steps[bias] = [json.loads(x)["steps"] for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert max(steps[0]) > 1 and steps[100] == [1] * 12  # STOP drawn at the first step, every episode
