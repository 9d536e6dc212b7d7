"""The default pipeline (rooms -> lstm + cnn -> CMA -> DAgger -> evaluation) through the real
`vln run`, shrunk to seconds: every built-in default composes, trains, evaluates and writes its run
dir, and `vln table` / `vln plot` read it."""

import json

from thesis_helpers import TINY_ENV

TINY = [
    *(f"env.{k}={v}" for k, v in TINY_ENV.items()),
    "env.resolution=36",
    "trainer.iterations=1", "trainer.update_size=2", "trainer.epochs=1", "trainer.batch_size=2",
    "policy.hidden_size=16", "policy.instruction_hidden_size=8", "policy.visual_size=8",
    "visual.channels=[4,4,4]", "eval.max_episodes=2",
]


def test_default_pipeline_runs_and_is_read_by_table_and_plot(vln_cli, tmp_path):
    result = vln_cli("run", *TINY, "aux=[gid]", "hydra.run.dir=run")
    assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "run"
    results = json.loads((run / "results.json").read_text())
    assert results["status"] == "ok"
    assert results["choices"] | {"logger": None} == {
        "env": "rooms", "encoder": "lstm", "visual": "cnn", "policy": "cma", "aux": ["gid"],
        "trainer": "dagger", "logger": None, "experiment": None}
    assert set(results["splits"]) == {"val_seen", "val_unseen"}
    assert {"ndtw", "spl", "pl", "sr", "ne", "os", "sdtw"} <= set(results["splits"]["val_unseen"])
    logged = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert any("aux/gid" in r and "loss/task" in r for r in logged)

    table = vln_cli("table", str(run), "--scale", "100")
    assert table.returncode == 0, table.stderr
    assert "nDTW" in table.stdout and "SR" in table.stdout
    plot = vln_cli("plot", str(run))
    assert plot.returncode == 0, plot.stderr
    assert (run / "plots" / "aux_losses.png").stat().st_size > 1000
