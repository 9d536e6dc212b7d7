"""`vln plot` draws PNGs from a run's metrics.jsonl."""

from __future__ import annotations

import json
import math

import pytest

from vln.errors import UserError
from vln.plot import main, read_metrics, running_mean

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _write_run(run_dir, lines):
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "metrics.jsonl").write_text("".join(lines))


def _synthetic(run_dir):
    lines = []
    for step in range(1, 61):
        record = {"step": step, "loss/task": 2.0 / step, "loss/total": 2.5 / step, "lr": 2.5e-4}
        for i, task in enumerate(["cpca", "pbl", "gid", "adp"]):
            record[f"aux/{task}"] = 1.0 + i + math.sin(step)
        record["aux/adp/marginal_kl"] = 3.9
        record["fusion/entropy"] = 1.2
        record["fusion/weight/cpca"] = 0.25
        lines.append(json.dumps(record) + "\n")
    lines.append(json.dumps({"step": 61, "eval/val_seen/sr": 0.4, "eval/val_unseen/sr": 0.3}) + "\n")
    lines.append('{"step": 62, "loss/ta')  # torn last line of a killed run
    _write_run(run_dir, lines)


def test_plot_writes_aux_training_eval_and_fusion_figures(tmp_path, capsys):
    _synthetic(tmp_path)
    written = main([str(tmp_path)])
    names = sorted(p.name for p in written)
    assert names == ["aux_losses.png", "eval.png", "fusion.png", "training.png"]
    for path in written:
        assert path.parent == tmp_path / "plots"
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 5000
    assert str(tmp_path / "plots" / "aux_losses.png") in capsys.readouterr().out


def test_only_the_figures_the_metrics_allow(tmp_path):
    _write_run(tmp_path, [json.dumps({"step": s, "loss/task": 1.0 / s}) + "\n" for s in range(1, 5)])
    assert [p.name for p in main([str(tmp_path), "--window", "2"])] == ["training.png"]


def test_series_keep_finite_numbers_in_step_order(tmp_path):
    _write_run(tmp_path, ['{"step": 1, "aux/gid": 1.5, "note": "x", "bad": NaN}\n',
                          '{"step": 2, "aux/gid": 1.0, "done": true}\n'])
    assert read_metrics(tmp_path / "metrics.jsonl") == {"aux/gid": [(1, 1.5), (2, 1.0)]}


def test_running_mean_is_trailing():
    assert running_mean([1.0, 3.0, 5.0, 7.0], 2) == [1.0, 2.0, 4.0, 6.0]


@pytest.mark.parametrize("content,match", [
    (None, "no metrics file"),
    ('{"step": 1, "a": 1}\nnot json\n{"step": 2}\n', "metrics.jsonl:2"),
    ('{"a": 1}\n', "integer 'step'"),
    ('{"step": 1, "note": "text only"}\n', "no numeric metrics"),
])
def test_bad_run_dirs_fail_with_one_line_saying_where(tmp_path, content, match):
    if content is not None:
        _write_run(tmp_path, [content])
    with pytest.raises(UserError, match=match):
        main([str(tmp_path)])


def test_vln_plot_command(tmp_path, vln_cli):
    _synthetic(tmp_path / "run")
    done = vln_cli("plot", str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "run" / "plots" / "aux_losses.png").is_file()
    missing = vln_cli("plot", str(tmp_path / "nowhere"))
    assert missing.returncode == 2 and "no metrics file" in missing.stderr
