"""Preemption: SIGTERM / kill -9 / submitit's requeue signal, then resume = the uninterrupted run."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from safetensors.torch import load_file

TOY = ["env=corridor", "policy=linear", "trainer=oneloop", "~encoder", "~visual",
       "trainer.checkpoint_every=10"]


def _results(run: Path) -> dict:
    return json.loads((run / "results.json").read_text())


def _final_weights(run: Path) -> dict:
    return load_file(str(run / "checkpoints" / "final" / "tensors.safetensors"))


def _same_weights(a: Path, b: Path) -> bool:
    wa, wb = _final_weights(a), _final_weights(b)
    return wa.keys() == wb.keys() and all(bool((wa[k] == wb[k]).all()) for k in wa)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The reference: the same run, never stopped."""
    root = tmp_path_factory.mktemp("reference")
    env = {**os.environ, "WANDB_MODE": "disabled", "VLN_DATA_DIR": str(root / "data"),
           "VLN_PLUGINS": "toy_plugin",
           "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")])}
    result = subprocess.run([sys.executable, "-m", "vln", "run", *TOY, "hydra.run.dir=ref"], cwd=root,
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    return root / "ref"


@pytest.mark.parametrize("sig", ["SIGTERM", pytest.param("SIGUSR1", marks=pytest.mark.slow)])
def test_signal_checkpoints_exits_cleanly_and_resume_matches(toy, vln_cli, tmp_path, uninterrupted, sig):
    stopped = vln_cli("run", *TOY, "trainer.signal_at=25", f"trainer.signal={sig}", "hydra.run.dir=b")
    assert stopped.returncode == 0, stopped.stderr
    run = tmp_path / "b"
    record = _results(run)
    assert record["status"] == "preempted" and sig in record["error"], record
    assert "splits" not in record and not (run / "checkpoints" / "final").exists()
    steps = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert steps[-1] in {"step_000000025", "step_000000026"}, steps  # saved at the update it was asked

    resumed = vln_cli("run", *TOY, "trainer.signal_at=25", f"trainer.signal={sig}", "hydra.run.dir=b",
                      "resume=true")
    assert resumed.returncode == 0, resumed.stderr
    assert _results(run)["status"] == "ok"
    assert _results(run)["splits"] == _results(uninterrupted)["splits"]
    assert _same_weights(run, uninterrupted)


def test_a_signal_in_evaluation_stops_it_and_resume_evaluates_again(toy, vln_cli, tmp_path, uninterrupted):
    """The final evaluation takes minutes on a real benchmark, longer than a grace period."""
    # two envs of four episodes each: the third an env starts is mid-evaluation (an env done with
    # its share pauses rather than resetting on)
    stopped = vln_cli("run", *TOY, "env.signal_at_val_episode=3", "eval.num_envs=2", "hydra.run.dir=b")
    assert stopped.returncode == 0, stopped.stderr
    run = tmp_path / "b"
    record = _results(run)
    assert record["status"] == "preempted" and "SIGTERM" in record["error"], record
    assert "splits" not in record and not (run / "episodes.jsonl").exists()
    assert _same_weights(run, uninterrupted)  # training had finished: its final checkpoint stands

    resumed = vln_cli("run", *TOY, "hydra.run.dir=b", "resume=true")
    assert resumed.returncode == 0, resumed.stderr
    assert _results(run)["status"] == "ok"
    assert _results(run)["splits"] == _results(uninterrupted)["splits"]


@pytest.mark.slow
def test_kill_9_loses_only_the_work_since_the_last_checkpoint(toy, vln_cli, tmp_path, uninterrupted):
    env = {**os.environ, "WANDB_MODE": "disabled", "VLN_DATA_DIR": str(tmp_path / "data")}
    proc = subprocess.Popen([sys.executable, "-m", "vln", "run", *TOY, "trainer.sleep_s=0.1",
                             "hydra.run.dir=k"], cwd=tmp_path, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    checkpoints, metrics = tmp_path / "k" / "checkpoints", tmp_path / "k" / "metrics.jsonl"

    def logged() -> list[int]:
        lines = metrics.read_text().splitlines() if metrics.is_file() else []
        return [json.loads(line)["step"] for line in lines if line.endswith("}") and "loss/task" in line]

    deadline = time.monotonic() + 300
    while not (checkpoints / "step_000000020").is_dir() or max(logged(), default=0) < 22:
        assert proc.poll() is None and time.monotonic() < deadline, "the run ended before step 22"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)  # some updates after the checkpoint of step 20 are lost
    proc.wait()
    last = max(int(p.name.split("_")[1]) for p in checkpoints.glob("step_*"))
    killed = logged()
    assert 20 <= last <= max(killed) < 59

    resumed = vln_cli("run", *TOY, "hydra.run.dir=k", "resume=true")
    assert resumed.returncode == 0, resumed.stderr
    steps = logged()
    assert steps[:len(killed)] == list(range(len(killed)))
    assert steps[len(killed):] == list(range(last, 60))  # redone from the last checkpoint, no earlier
    assert _results(tmp_path / "k")["splits"] == _results(uninterrupted)["splits"]
    assert _same_weights(tmp_path / "k", uninterrupted)


@pytest.mark.slow
def test_submitit_requeues_on_its_signal_and_the_job_resumes(toy, vln_cli, tmp_path, uninterrupted):
    """USR2 (submitit's preemption signal) -> checkpoint -> submitit requeues -> resume=true continues."""
    result = vln_cli("run", "-m", *TOY, "trainer.signal_at=25", "trainer.signal=SIGUSR2", "resume=true",
                     "hydra/launcher=submitit_local", "hydra.sweep.dir=sweep")
    assert result.returncode == 0, result.stderr
    logs = "".join(p.read_text() for p in (tmp_path / "sweep" / ".submitit").rglob("*_log.*"))
    assert "Requeued job" in logs and logs.count("Starting with JobEnvironment") == 2, logs[-2000:]
    job = tmp_path / "sweep" / "0"
    steps = [json.loads(line)["step"] for line in (job / "metrics.jsonl").read_text().splitlines()
             if "loss/task" in line]
    assert steps == list(range(60))  # the requeued job went on from its checkpoint: nothing redone
    assert _results(job)["status"] == "ok"
    assert _results(job)["splits"] == _results(uninterrupted)["splits"]
    assert _same_weights(job, uninterrupted)
    assert json.loads((tmp_path / "sweep" / "summary.json").read_text())["num_failed"] == 0
