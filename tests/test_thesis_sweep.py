"""The thesis sweep end to end through the real `vln` command: rows train and evaluate, `vln table`
prints them in the thesis's layout, and a failed job is a row that says why while the others stand.

Every run uses the tiny benchmark and budget of ``thesis_helpers``; models are tiny local ones
built by the helpers or the packaged MiniLM, never downloaded.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from thesis_helpers import (
    EXPERIMENTS,
    FAILING_SWEEP,
    TINY_BUDGET,
    sweep_with_failures,
    table_rows,
    thesis_world,
    vln,
    world_env,
)

THESIS_COLUMNS = ["ndtw", "spl", "pl", "sr"]
MATCHED = {"baseline", "starter", "roberta", "roberta_ft", "aux", "aux_roberta"}  # rows the thesis has


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return thesis_world(tmp_path_factory.getbasetemp() / "thesis-world")


def _ok(proc) -> None:
    assert proc.returncode == 0, proc.stderr[-3000:]


def _table(sweep: Path, world: dict[str, Path], fmt: str) -> str:
    proc = vln("table", str(sweep), "--reference", "thesis", "--scale", "100", "--format", fmt,
               cwd=world["root"], env=world_env(world))
    _ok(proc)
    return proc.stdout


def test_a_failed_job_is_a_row_that_says_so(world: dict[str, Path]) -> None:
    """No RoBERTa and no starter checkpoint: those rows fail and say why; the others stand."""
    sweep, proc = sweep_with_failures(world)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "2 job(s) of the sweep failed" in proc.stderr
    summary = json.loads((sweep / "summary.json").read_text())
    assert (summary["num_jobs"], summary["num_failed"]) == (4, 2)

    rows = table_rows(_table(sweep, world, "csv"))
    assert set(rows) == {*FAILING_SWEEP, "published: RoBERTa, MLM fine-tuned on the instructions",
                         "published: aux tasks (CPC|A, PBL, GID, ADP)", "published: aux tasks + RoBERTa"}
    for name in ("baseline", "stop"):
        row = rows[f"thesis/{name}"]
        assert (row["status"], row["runs"], row["failed"]) == ("ok", "1", "0")
        assert all(row[f"{m}_n"] == "1" and row[f"{m}_mean"] != "" for m in THESIS_COLUMNS)
    assert float(rows["thesis/stop"]["sr_mean"]) == 0.0 and float(rows["thesis/stop"]["pl_mean"]) == 0.0
    assert rows["thesis/baseline"]["ndtw_thesis"] == "30.86"
    for name in ("roberta", "starter"):
        row = rows[f"thesis/{name}"]
        assert (row["status"], row["runs"], row["failed"]) == ("failed (1 of 1 seeds)", "1", "1")
        assert row["ndtw_n"] == "0" and row["ndtw_mean"] == ""
        assert row["ndtw_thesis"] != ""  # the published figure still stands beside

    text = _table(sweep, world, "markdown")
    header = next(line for line in text.splitlines() if line.startswith("| configuration"))
    assert header == ("| configuration | seeds | thesis row | nDTW | nDTW [thesis] | SPL | SPL [thesis] | "
                      "PL | PL [thesis] | SR | SR [thesis] |")
    notes = {line.split(":")[0][2:]: line for line in text.splitlines() if line.startswith("- ")}
    assert "seed 0:" in notes["thesis/roberta"] and "'roberta-base': no local copy" in notes["thesis/roberta"]
    assert "VLN_STARTER_CHECKPOINT" in notes["thesis/starter"]


def _results(run_dir: Path) -> dict:
    return json.loads((run_dir / "results.json").read_text())


@pytest.mark.slow
def test_the_whole_sweep_and_its_table(world: dict[str, Path]) -> None:
    """Every row of the thesis group, two seeds, with the joblib launcher, then the table."""
    root = world["root"]
    env = world_env(world, VLN_ROBERTA=str(world["roberta"]))
    # The starter-code checkpoint: trained by an earlier run, evaluated by the sweep as it is.
    source = root / "starter-source"
    _ok(vln("run", "experiment=thesis/baseline", "seed=5", f"hydra.run.dir={source}", *TINY_BUDGET, cwd=root,
            env=env))
    checkpoint = source / "checkpoints" / "final"
    trained = _results(source)["splits"]["val_unseen"]

    sweep = root / "sweep-all"
    _ok(vln("run", "-m", "experiment=glob(thesis/*)", "seed=0,1", "hydra/launcher=joblib",
            "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}", *TINY_BUDGET, cwd=root,
            env={**env, "VLN_STARTER_CHECKPOINT": str(checkpoint)}))
    rows = table_rows(_table(sweep, world, "csv"))
    assert set(rows) == {f"thesis/{n}" for n in EXPERIMENTS}  # all six published rows matched
    for name in EXPERIMENTS:
        row = rows[f"thesis/{name}"]
        assert (row["status"], row["runs"]) == ("ok", "2"), name
        assert all(row[f"{m}_n"] == "2" for m in THESIS_COLUMNS), name
        assert (row["thesis_row"] != "") == (name in MATCHED), name
        assert (row["ndtw_thesis"] != "") == (name in MATCHED), name
    assert float(rows["thesis/oracle"]["sr_mean"]) == 100.0
    assert float(rows["thesis/stop"]["sr_mean"]) == 0.0
    # No training happened in the starter row: both seeds reproduce the checkpoint's own evaluation.
    starter = rows["thesis/starter"]
    assert float(starter["ndtw_mean"]) == pytest.approx(100 * trained["ndtw"])
    assert float(starter["pl_mean"]) == pytest.approx(trained["pl"])
    assert float(starter["ndtw_ci95"]) == pytest.approx(0.0, abs=1e-9)
    fine_tuned = list((world["cache"] / "mlm").glob("*/mlm.json"))
    assert len(fine_tuned) == 1  # roberta_ft fine-tuned once, both seeds reused it

    # `vln eval` of the same checkpoint as the starter row: the documented one-off command.
    out = root / "starter-eval"
    _ok(vln("eval", f"checkpoint={checkpoint}", "experiment=thesis/starter", f"hydra.run.dir={out}", cwd=root,
            env=env))
    record = _results(out)
    assert record["choices"]["experiment"] == "thesis/starter"
    assert record["splits"]["val_unseen"]["ndtw"] == pytest.approx(trained["ndtw"])
