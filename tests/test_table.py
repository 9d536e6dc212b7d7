"""vln.table on synthetic run and sweep dirs written the way vln.experiment writes results.json."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from pathlib import Path
from typing import Any

import pytest

from vln import table as T
from vln.errors import UserError

VLN_METRICS = ["ndtw", "spl", "pl", "sr"]
T_975 = {1: 12.706204736, 2: 4.302652730, 4: 2.776445105, 9: 2.262157163, 29: 2.045229642}  # t tables


def write_run(run_dir: Path, experiment: str | None, seed: int,
              splits: dict[str, dict[str, float]] | None = None, *, status: str = "ok",
              error: str | None = None, encoder: str = "bert",
              overrides: list[str] | None = None, logger: list[str] | None = None, policy: str = "cma",
              eval_splits: list[str] | None = None, table_metrics: list[str] | None = None) -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {
        "status": status,
        "choices": {"env": "rooms", "encoder": encoder, "visual": "resnet", "policy": policy,
                    "trainer": "dagger", "aux": [], "logger": logger or ["local"], "experiment": experiment},
        "overrides": ([f"experiment={experiment}"] if experiment else []) + (overrides or [])
        + [f"seed={seed}"],
        "seed": seed,
    }
    if error is not None:
        record["error"] = error
    if status == "ok":
        record["splits"] = splits
        record["eval_splits"] = eval_splits or list(splits)
        record["table_metrics"] = table_metrics or VLN_METRICS
    # sort_keys as vln.io.atomic_write_json does: the split order must come from eval_splits.
    (run_dir / "results.json").write_text(json.dumps(record, indent=2, sort_keys=True), encoding="utf-8")
    return run_dir


def vln_metrics(base: float) -> dict[str, float]:
    return {"ndtw": base, "spl": base / 2, "pl": 10 * base, "sr": base / 4, "ne": 1 - base}


@pytest.fixture()
def sweep(tmp_path: Path) -> Path:
    """Thesis-like sweep: baseline and roberta with 3 seeds, aux with one failed seed, one all-failed."""
    root = tmp_path / "multirun" / "2026-12-12" / "10-00-00"
    job = 0
    bases = {"thesis/baseline": [0.2, 0.4, 0.6], "thesis/roberta": [0.5, 0.5, 0.8],
             "thesis/aux": [0.3, None, 0.4]}
    for experiment, values in bases.items():
        for seed, base in enumerate(values):
            if base is None:
                write_run(root / str(job), experiment, seed, status="failed",
                          error="RuntimeError: CUDA out of memory\nTraceback ...")
            else:
                write_run(root / str(job), experiment, seed,
                          {"val_unseen": vln_metrics(base), "val_seen": vln_metrics(base + 0.1)},
                          eval_splits=["val_unseen", "val_seen"],
                          encoder="roberta" if "roberta" in experiment else "bert")
            job += 1
    for seed in range(2):
        write_run(root / str(job), "thesis/aux_progress", seed, status="failed", error="ValueError: bad")
        job += 1
    return root


def by_label(tab: T.Table) -> dict[str, T.Row]:
    return {row.label: row for row in tab.rows}


# --------------------------------------------------------------------------- statistics

@pytest.mark.parametrize(("dof", "expected"), sorted(T_975.items()))
def test_t_critical_matches_published_tables(dof: int, expected: float) -> None:
    assert T.t_critical(dof) == pytest.approx(expected, abs=1e-8)


def test_t_critical_matches_scipy_where_available() -> None:
    stats = pytest.importorskip("scipy.stats")
    for dof in (1, 2, 3, 5, 8, 15, 50):
        for conf in (0.9, 0.95, 0.99):
            assert T.t_critical(dof, conf) == pytest.approx(stats.t.ppf(0.5 + conf / 2, dof), rel=1e-10)


def test_stat_ci_by_hand() -> None:
    # mean 0.4, sample sd 0.2, n 3: half-width t(0.975, 2) * 0.2 / sqrt(3).
    stat = T.Stat.of([0.2, 0.4, 0.6])
    assert stat.mean == pytest.approx(0.4)
    assert stat.ci == pytest.approx(4.302652730 * 0.2 / math.sqrt(3), rel=1e-9)
    assert T.Stat.of([0.7]) == T.Stat(0.7, None, 1)


# --------------------------------------------------------------------------- aggregation

def test_rows_pool_seeds_per_configuration(sweep: Path) -> None:
    tab = T.build_table([sweep])
    rows = by_label(tab)
    assert list(rows) == ["thesis/aux", "thesis/baseline", "thesis/roberta", "thesis/aux_progress"]
    assert tab.splits == ["val_unseen"]  # the first eval split, although results.json sorts keys
    assert tab.metrics == VLN_METRICS
    base = rows["thesis/baseline"]
    assert (base.runs, base.failed, base.status) == (3, 0, "ok")
    stat = base.values[("val_unseen", "ndtw")]
    assert stat.n == 3 and stat.mean == pytest.approx(0.4)
    assert stat.ci == pytest.approx(4.302652730 * 0.2 / math.sqrt(3), rel=1e-9)
    assert base.values[("val_unseen", "pl")].mean == pytest.approx(4.0)


def test_failed_seed_is_reported_and_other_rows_stand(sweep: Path) -> None:
    rows = by_label(T.build_table([sweep]))
    aux = rows["thesis/aux"]
    assert aux.status == "failed (1 of 3 seeds)"
    assert aux.values[("val_unseen", "ndtw")].n == 2
    assert aux.values[("val_unseen", "ndtw")].mean == pytest.approx(0.35)
    assert aux.failures[0].startswith("seed 1: RuntimeError: CUDA out of memory (")
    dead = rows["thesis/aux_progress"]
    assert dead.status == "failed (2 of 2 seeds)" and dead.values == {}
    text = T.render(T.build_table([sweep]), "markdown")
    assert re.search(r"\| thesis/aux \| failed \(1 of 3 seeds\) \| 0\.350 ± ", text)
    assert "| thesis/aux_progress | failed (2 of 2 seeds) | — | — | — | — |" in text
    assert "- thesis/aux: seed 1: RuntimeError: CUDA out of memory" in text
    assert "| thesis/baseline | 3 | 0.400 ± 0.497 | 0.200 ± 0.248 | 4.00 ± 4.97 | 0.100 ± 0.124 |" in text


def test_a_job_that_never_finished_counts_as_failed(tmp_path: Path) -> None:
    write_run(tmp_path / "0", "thesis/baseline", 0, {"val_unseen": vln_metrics(0.2)})
    write_run(tmp_path / "1", "thesis/baseline", 1, status="running")
    row = T.build_table([tmp_path]).rows[0]
    assert row.status == "failed (1 of 2 seeds)"
    assert "still running, or killed" in row.failures[0]


def test_loggers_and_hydra_settings_do_not_split_rows(tmp_path: Path) -> None:
    write_run(tmp_path / "a", "thesis/baseline", 0, {"val_unseen": vln_metrics(0.2)}, logger=["local"],
              overrides=["hydra/launcher=joblib"])
    write_run(tmp_path / "b", "thesis/baseline", 1, {"val_unseen": vln_metrics(0.4)},
              logger=["local", "wandb"], overrides=["logger=[local,wandb]"])
    tab = T.build_table([tmp_path])
    assert len(tab.rows) == 1 and tab.rows[0].runs == 2


def test_overrides_make_distinct_rows_labelled_by_what_differs(tmp_path: Path) -> None:
    for lr, base in (("1e-3", 0.2), ("2.5e-4", 0.6)):
        for seed in range(2):
            write_run(tmp_path / f"{lr}-{seed}", "thesis/baseline", seed, {"val_unseen": vln_metrics(base)},
                      overrides=[f"trainer.lr={lr}"])
    write_run(tmp_path / "stop", None, 0, {"val_unseen": vln_metrics(0.0)}, policy="stop")
    write_run(tmp_path / "random", None, 0, {"val_unseen": vln_metrics(0.05)}, policy="random")
    rows = by_label(T.build_table([tmp_path]))
    assert set(rows) == {"thesis/baseline trainer.lr=1e-3", "thesis/baseline trainer.lr=2.5e-4",
                         "policy=random", "policy=stop"}
    assert rows["thesis/baseline trainer.lr=2.5e-4"].values[("val_unseen", "ndtw")].mean == pytest.approx(0.6)


def test_single_run_dir_and_results_file_and_overlapping_paths(tmp_path: Path) -> None:
    run = write_run(tmp_path / "outputs" / "run", None, 3, {"val_unseen": vln_metrics(0.3)})
    tab = T.build_table([run, run / "results.json", tmp_path])
    assert len(tab.rows) == 1 and tab.rows[0].runs == 1
    assert tab.rows[0].values[("val_unseen", "sr")] == T.Stat(0.075, None, 1)
    assert tab.rows[0].label.startswith("env=rooms encoder=bert")


def test_rerun_seed_keeps_the_newest_and_says_so(tmp_path: Path) -> None:
    old = write_run(tmp_path / "old", "thesis/baseline", 0, {"val_unseen": vln_metrics(0.2)})
    new = write_run(tmp_path / "new", "thesis/baseline", 0, {"val_unseen": vln_metrics(0.6)})
    os.utime(old / "results.json", (1_000_000, 1_000_000))
    tab = T.build_table([tmp_path])
    assert tab.rows[0].runs == 1
    assert tab.rows[0].values[("val_unseen", "ndtw")].mean == pytest.approx(0.6)
    assert tab.notes == [f"seed 0 appears twice; using {new}, not {old}"]


# --------------------------------------------------------------------------- columns, splits, sort

def test_metrics_and_split_selection(sweep: Path) -> None:
    tab = T.build_table([sweep], metrics="sr,ne", split="val_seen")
    assert tab.columns == [("val_seen", "sr"), ("val_seen", "ne")]
    assert by_label(tab)["thesis/baseline"].values[("val_seen", "ne")].mean == pytest.approx(0.5)


def test_all_splits_gives_a_split_column(sweep: Path) -> None:
    tab = T.build_table([sweep], split="all", metrics=["ndtw"])
    measured = [(r.label, r.split) for r in tab.rows if r.label == "thesis/baseline"]
    assert measured == [("thesis/baseline", "val_seen"), ("thesis/baseline", "val_unseen")]
    text = T.render(tab, "markdown")
    assert "| configuration | split | seeds | nDTW |" in text
    assert "| thesis/baseline | val_seen | 3 | 0.500 ± 0.497 |" in text
    assert text.count("CUDA out of memory") == 1


def test_several_splits_give_column_groups(sweep: Path) -> None:
    tab = T.build_table([sweep], split="val_unseen,val_seen", metrics="ndtw")
    assert tab.columns == [("val_unseen", "ndtw"), ("val_seen", "ndtw")]
    assert "| configuration | seeds | val_unseen nDTW | val_seen nDTW |" in T.render(tab, "markdown")


def test_sort_best_first_by_metric_direction(sweep: Path) -> None:
    order = [r.label for r in T.build_table([sweep], sort="ndtw").rows]
    assert order == ["thesis/roberta", "thesis/baseline", "thesis/aux", "thesis/aux_progress"]
    order = [r.label for r in T.build_table([sweep], sort="ne", metrics="ne").rows]  # lower is better
    assert order == ["thesis/roberta", "thesis/baseline", "thesis/aux", "thesis/aux_progress"]
    order = [r.label for r in T.build_table([sweep], sort="-ndtw").rows]
    assert order == ["thesis/aux", "thesis/baseline", "thesis/roberta", "thesis/aux_progress"]


def test_scale_multiplies_rates_only(sweep: Path) -> None:
    text = T.render(T.build_table([sweep], scale=100), "markdown")
    assert "| thesis/baseline | 3 | 40.00 ± 49.68 | 20.00 ± 24.84 | 4.00 ± 4.97 | 10.00 ± 12.42 |" in text
    assert "rates ×100" in text


# --------------------------------------------------------------------------- reference figures

def test_thesis_reference_beside_matching_rows(sweep: Path) -> None:
    tab = T.build_table([sweep], reference="thesis", scale=100)
    rows = by_label(tab)
    assert rows["thesis/baseline"].reference_label == "RxR-Habitat baseline (CMA, BERT features)"
    assert rows["thesis/baseline"].reference[("val_unseen", "ndtw")] == pytest.approx(0.3086)
    published_only = [r.reference_label for r in tab.rows if not r.runs]
    assert published_only == ["starter-code checkpoint, no training",
                              "RoBERTa, MLM fine-tuned on the instructions", "aux tasks + RoBERTa"]
    text = T.render(tab, "markdown")
    assert "| nDTW | nDTW [thesis] | SPL | SPL [thesis] | PL | PL [thesis] | SR | SR [thesis] |" in text
    assert ("| 40.00 ± 49.68 | 30.86 | 20.00 ± 24.84 | 11.96 | 4.00 ± 4.97 | 7.33 | 10.00 ± 12.42 | 13.93 |"
            in text)
    assert "|  |  | aux tasks + RoBERTa |  | 37.48 |  | 7.24 |  | 6.64 |  | 8.61 |" in text
    assert "0.309" in T.render(T.build_table([sweep], reference="thesis"), "markdown")  # scale 1


def test_a_reference_sets_the_default_columns_to_its_layout(tmp_path: Path) -> None:
    """The embedded benchmark lists SPL first; beside the thesis the columns are the thesis's."""
    rooms_order = ["spl", "sr", "ndtw", "pl", "ne"]
    write_run(tmp_path / "0", "thesis/aux_progress", 0, {"val_unseen": vln_metrics(0.5)},
              table_metrics=rooms_order)
    assert T.build_table([tmp_path]).metrics == rooms_order
    assert T.build_table([tmp_path], reference="thesis").metrics == ["ndtw", "spl", "pl", "sr"]
    assert T.build_table([tmp_path], reference="thesis", metrics="ne,sr").metrics == ["ne", "sr"]
    row = by_label(T.build_table([tmp_path], reference="thesis"))["thesis/aux_progress"]
    assert row.reference_label is None and row.values[("val_unseen", "ndtw")].mean == 0.5


def test_misra_reference_on_the_blocks_layout(tmp_path: Path) -> None:
    metrics = ["distance_error", "distance_error_median"]
    for name, (dev, test) in {"stop": (5.93, 6.23), "bandit": (3.5, 3.9)}.items():
        for seed in range(2):
            write_run(tmp_path / f"{name}{seed}", f"misra/{name}", seed,
                      {"dev": {"distance_error": dev + seed, "distance_error_median": dev - 0.2},
                       "test": {"distance_error": test, "distance_error_median": test - 0.1}},
                      eval_splits=["dev", "test"], table_metrics=metrics)
    tab = T.build_table([tmp_path], split="dev,test", reference="misra", sort="distance_error")
    assert [r.label for r in tab.rows][:2] == ["misra/bandit", "misra/stop"]
    stop = by_label(tab)["misra/stop"]
    assert stop.reference == {("dev", "distance_error"): 5.95, ("dev", "distance_error_median"): 5.71}
    header = T.render(tab, "markdown").splitlines()[2]
    assert header == ("| configuration | seeds | misra row | dev mean DE | dev mean DE [misra] | "
                      "dev median DE | dev median DE [misra] | test mean DE | test median DE |")
    with pytest.raises(UserError, match="the misra figures are for split 'dev'"):
        T.build_table([tmp_path], split="test", reference="misra")


# --------------------------------------------------------------------------- formats

def _markdown_cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


@pytest.mark.parametrize("reference", [None, "thesis"])
def test_markdown_is_a_rectangular_pipe_table(sweep: Path, reference: str | None) -> None:
    text = T.render(T.build_table([sweep], reference=reference), "markdown")
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    widths = {len(_markdown_cells(ln)) for ln in lines}
    assert len(widths) == 1
    assert re.fullmatch(r"\|(:?---:?\|)+", lines[1])
    assert len(lines) == 2 + len(T.build_table([sweep], reference=reference).rows)


def test_csv_parses_with_full_precision_values(sweep: Path) -> None:
    tab = T.build_table([sweep], reference="thesis", scale=100)
    records = list(csv.DictReader(io.StringIO(T.render(tab, "csv"))))
    assert len(records) == len(tab.rows)
    base = next(r for r in records if r["configuration"] == "thesis/baseline")
    assert float(base["ndtw_mean"]) == pytest.approx(40.0)
    assert float(base["ndtw_ci95"]) == pytest.approx(100 * 4.302652730 * 0.2 / math.sqrt(3), rel=1e-9)
    assert int(base["ndtw_n"]) == 3 and float(base["ndtw_thesis"]) == pytest.approx(30.86)
    assert (base["experiment"], base["encoder"], base["aux"], base["policy"]) == ("thesis/baseline", "bert",
                                                                                  "[]", "cma")
    assert float(base["pl_mean"]) == pytest.approx(4.0)  # metres, not scaled
    aux = next(r for r in records if r["configuration"] == "thesis/aux")
    assert (aux["status"], aux["runs"], aux["failed"]) == ("failed (1 of 3 seeds)", "3", "1")
    published = [r for r in records if r["status"] == "published"]
    assert len(published) == 3 and all(r["ndtw_mean"] == "" for r in published)


def test_latex_rows_match_the_column_spec_and_are_escaped(sweep: Path) -> None:
    text = T.render(T.build_table([sweep], reference="thesis", scale=100), "latex")
    lines = text.splitlines()
    spec = re.search(r"\\begin\{tabular\}\{([lr]+)\}", text).group(1)
    body = [ln for ln in lines if ln.endswith(r"\\")]
    assert body and all(len(re.split(r"(?<!\\)&", ln)) == len(spec) for ln in body)
    assert text.count(r"\begin{tabular}") == text.count(r"\end{tabular}") == 1
    assert r"$\pm$" in text and r"CPC\textbar{}A" in text
    for ln in lines:
        if not ln.startswith("%"):
            assert not re.search(r"(?<!\\)[_%#]", ln), ln


def test_unknown_format_is_a_user_error(sweep: Path) -> None:
    with pytest.raises(UserError, match="unknown table format 'html'"):
        T.render(T.build_table([sweep]), "html")


# --------------------------------------------------------------------------- bad input and CLI

def test_bad_input_gives_one_line_user_errors(tmp_path: Path, sweep: Path) -> None:
    with pytest.raises(UserError, match="no such run or sweep directory"):
        T.build_table([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no results.json under"):
        T.build_table([tmp_path / "empty"])
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.json").write_text('{"status": "ok", "splits": ', encoding="utf-8")
    with pytest.raises(UserError, match=r"bad/results.json: unreadable results file"):
        T.build_table([bad])
    for kwargs, message in [({"metrics": "nope"}, r"metric\(s\) \['nope'\] not in any finished run"),
                            ({"split": "test"}, r"split\(s\) \['test'\] not in any finished run"),
                            ({"sort": "sdtw"}, "cannot sort by 'sdtw'"),
                            ({"reference": "paper"}, "unknown reference 'paper'")]:
        with pytest.raises(UserError, match=message) as info:
            T.build_table([sweep], **kwargs)
        assert "\n" not in str(info.value)


def test_main_prints_the_table(sweep: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert T.main([str(sweep), "--format", "csv", "--metrics", "sr", "--sort", "sr", "--scale", "100"]) == 0
    records = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [r["configuration"] for r in records][0] == "thesis/roberta"
    assert float(records[0]["sr_mean"]) == pytest.approx(100 * 0.6 / 4)
