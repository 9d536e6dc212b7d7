"""The `vln` command end to end on the corridor toy plugin: run dir, errors, eval, sweeps."""

import json
import os
import re
from pathlib import Path

import pytest

TOY = ["env=corridor", "policy=linear", "trainer=oneloop", "~encoder", "~visual"]


def _run_dir(root: Path) -> Path:
    found = sorted(root.rglob("results.json"))
    assert found, f"no results.json under {root}"
    return found[-1].parent


def test_run_writes_the_run_directory(toy, vln_cli, tmp_path):
    result = vln_cli("run", *TOY, "hydra.run.dir=out")
    assert result.returncode == 0, result.stderr
    run = tmp_path / "out"
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "ok"
    assert results["choices"]["env"] == "corridor" and results["choices"]["policy"] == "linear"
    assert results["seed"] == 0 and set(results["splits"]) == {"val"}
    assert results["splits"]["val"]["sr"] >= 0.5  # the toy trainer learns the corridor
    for name in (".hydra/config.yaml", "metrics.jsonl", "metrics.csv", "episodes.jsonl"):
        assert (run / name).is_file(), name
    episodes = [json.loads(line) for line in (run / "episodes.jsonl").read_text().splitlines()]
    assert len(episodes) == 8 and all("path" in e and "metrics" in e for e in episodes)
    assert (run / "checkpoints" / "final" / "tensors.safetensors").is_file()


def test_same_seed_same_metrics(toy, vln_cli, tmp_path):
    a = vln_cli("run", *TOY, "seed=3", "hydra.run.dir=a")
    b = vln_cli("run", *TOY, "seed=3", "hydra.run.dir=b")
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    ra, rb = (json.loads((tmp_path / d / "results.json").read_text()) for d in "ab")
    assert ra["splits"] == rb["splits"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["encoder=nope"], "unknown encoder 'nope'; available: "),
        (["seed=[1,"], "bad override"),
        (["checkpoint=/does/not/exist"], "checkpoint not found: /does/not/exist"),
        (["hydra.run.dir=/proc/vln-out"], "not writable"),
        (["env.fail=true"], "corridor: asked to fail"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(toy, vln_cli, args, message):
    keys = {a.split("=")[0] for a in args}
    result = vln_cli("run", *(a for a in TOY if a.lstrip("~").split("=")[0] not in keys), *args)
    assert result.returncode == 2, result.stdout + result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("vln: error:")]
    assert len(errors) == 1 and message in errors[0], result.stderr
    assert "Traceback" not in result.stderr


def test_debug_shows_the_traceback(toy, vln_cli):
    result = vln_cli("run", *TOY, "env.fail=true", env={"VLN_DEBUG": "1"})
    assert result.returncode != 0 and "Traceback" in result.stderr


def test_cfg_job_prints_the_composed_config(toy, vln_cli):
    result = vln_cli("run", *TOY, "policy.hidden=5", "--cfg", "job")
    assert result.returncode == 0, result.stderr
    assert "hidden: 5" in result.stdout


def test_eval_reuses_the_checkpoint_config_without_training(toy, vln_cli, tmp_path):
    assert vln_cli("run", *TOY, "hydra.run.dir=train").returncode == 0
    trained = json.loads((tmp_path / "train/results.json").read_text())
    result = vln_cli("eval", f"checkpoint={tmp_path}/train/checkpoints/final", "hydra.run.dir=ev")
    assert result.returncode == 0, result.stderr
    evaluated = json.loads((tmp_path / "ev/results.json").read_text())
    assert evaluated["splits"] == trained["splits"]
    logged = (tmp_path / "ev/metrics.jsonl").read_text()
    assert "loss/task" not in logged and "eval/val/sr" in logged  # evaluated, not trained
    assert not (tmp_path / "ev/checkpoints").exists()

    other = vln_cli("eval", f"checkpoint={tmp_path}/train/checkpoints/final", "policy.hidden=5",
                    "hydra.run.dir=ev5")
    assert other.returncode == 2
    assert other.stderr.strip().splitlines()[-1].startswith("vln: error: checkpoint ")
    assert re.search(r"do not fit the Linear this config builds: \d+ tensors of another shape", other.stderr)
    assert "Traceback" not in other.stderr


@pytest.mark.parametrize("launcher", ["basic", "joblib"])
def test_multirun_with_a_failing_job(toy, vln_cli, tmp_path, launcher):
    extra = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"] if launcher == "joblib" else []
    result = vln_cli("run", "-m", *TOY, "env.fail=false,true", "hydra.sweep.dir=sweep", *extra)
    assert result.returncode == 2, result.stderr
    summary = json.loads((tmp_path / "sweep/summary.json").read_text())
    assert summary["num_jobs"] == 2 and summary["num_failed"] == 1
    statuses = {next(o for o in j["overrides"] if o.startswith("env.fail")): j["status"]
                for j in summary["jobs"]}
    assert statuses == {"env.fail=False": "ok", "env.fail=True": "failed"}
    failed = next(j for j in summary["jobs"] if j["status"] == "failed")
    assert "asked to fail" in failed["error"]


def test_wandb_logger_offline(toy, vln_cli, tmp_path):
    result = vln_cli("run", *TOY, "logger=[local,wandb]", "hydra.run.dir=w", env={"WANDB_MODE": "offline"})
    assert result.returncode == 0, result.stderr
    assert list((tmp_path / "w" / "wandb").glob("offline-run-*")), os.listdir(tmp_path / "w")
