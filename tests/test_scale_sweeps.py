"""Sweeps through Hydra launchers: each job in its own run dir, plugins loaded in every worker,
and `vln table` reading the sweep whichever launcher ran it."""

import csv
import importlib.util
import io
import json

import pytest

TOY = ["env=corridor", "policy=linear", "trainer=oneloop", "~encoder", "~visual"]
LAUNCHERS = {
    "joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
    "submitit_local": ["hydra/launcher=submitit_local"],
    # a local Ray cluster started by the launcher, sized to this machine, without its dashboard
    "ray": ["hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
            "+hydra.launcher.ray.init.include_dashboard=false"],
}
_no_ray = any(importlib.util.find_spec(m) is None for m in ("ray", "hydra_plugins.hydra_ray_launcher"))


@pytest.mark.parametrize("launcher", [
    "submitit_local",
    pytest.param("joblib", marks=pytest.mark.slow),
    pytest.param("ray", marks=[pytest.mark.slow,
                               pytest.mark.skipif(_no_ray, reason="needs the vln[ray] extra")]),
])
def test_two_job_sweep_lands_in_two_run_dirs_and_vln_table_reads_it(toy, vln_cli, tmp_path, launcher):
    result = vln_cli("run", "-m", *TOY, "seed=0,1", "hydra.sweep.dir=sweep", *LAUNCHERS[launcher])
    assert result.returncode == 0, result.stderr[-3000:]
    sweep = tmp_path / "sweep"
    summary = json.loads((sweep / "summary.json").read_text())
    assert summary["num_jobs"] == 2 and summary["num_failed"] == 0, summary
    runs = {json.loads((sweep / d / "results.json").read_text())["seed"]: sweep / d for d in ("0", "1")}
    assert set(runs) == {0, 1}
    for run in runs.values():  # the toy plugin (VLN_PLUGINS) was registered inside the worker
        record = json.loads((run / "results.json").read_text())
        assert record["status"] == "ok" and record["choices"]["env"] == "corridor"
        assert (run / "checkpoints" / "final").is_dir() and (run / ".hydra" / "config.yaml").is_file()

    table = vln_cli("table", "sweep", "--format", "csv")
    assert table.returncode == 0, table.stderr
    rows = list(csv.DictReader(io.StringIO(table.stdout)))
    assert len(rows) == 1, table.stdout  # the two seeds of one configuration pool into one row
    assert rows[0]["runs"] == "2" and rows[0]["failed"] == "0" and rows[0]["sr_n"] == "2", rows[0]
