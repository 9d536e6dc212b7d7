"""``vln table``: run and sweep directories -> one ablation table, seeds pooled, mean ± 95 % CI.

A sweep is only useful if its rows can be compared with each other and with the published figures,
so this module (a) pools the seeds of one configuration into mean ± Student-t 95 % CI, (b) keeps a
row for a configuration whose jobs failed, saying how many, rather than dropping it or the table,
and (c) carries the published tables it reproduces (``--reference thesis|misra``) to print beside.

A configuration is everything a run's ``results.json`` says about it except the seed: the Hydra
choices and the task overrides. Loggers and Hydra's own settings do not change results, so runs
that differ only in those pool together. No torch here: ``vln table`` must start fast.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vln.errors import UserError
from vln.metrics import DISPLAY_NAMES, LOWER_IS_BETTER, RATE_METRICS

RESULTS = "results.json"
FORMATS = ("markdown", "csv", "latex")
ALL_SPLITS = "all"
# Choices / override keys that never change what a run measures.
_IGNORED_KEYS = frozenset({"seed", "logger"})
_IGNORED_PREFIXES = ("hydra", "logger.", "logger/")
_CHOICE_ORDER = ("experiment", "env", "encoder", "visual", "policy", "aux", "trainer")


# --------------------------------------------------------------------------- reference figures

@dataclass(frozen=True)
class ReferenceRow:
    """One published row. ``names`` are the experiment (or policy) names that reproduce it."""

    label: str
    names: tuple[str, ...]
    values: dict[str, float]  # in the module's units: rates as fractions, lengths in metres


@dataclass(frozen=True)
class Reference:
    name: str
    source: str
    split: str | None  # the split the figures were measured on, None = shown beside any split
    rows: tuple[ReferenceRow, ...]
    # The publication's columns in its order: the default columns when it is shown beside, so
    # the table reads like the one it reproduces.
    metrics: tuple[str, ...] = ()


def _percent(values: dict[str, float]) -> dict[str, float]:
    """The thesis prints rates ×100; stored as fractions so ``--scale`` treats both sides alike."""
    return {k: v / 100.0 if k in RATE_METRICS else v for k, v in values.items()}


REFERENCES: dict[str, Reference] = {
    "thesis": Reference(
        name="thesis",
        source=("'Visual Language Navigation in Continuous Environments', master thesis, University of "
                "Padova 2022, Table 6.1 (RxR-Habitat; nDTW, SPL, SR ×100, PL in metres), as quoted in "
                "DESIGN.md"),
        split=None,
        rows=(
            ReferenceRow("RxR-Habitat baseline (CMA, BERT features)", ("baseline",),
                         _percent({"ndtw": 30.86, "spl": 11.96, "pl": 7.33, "sr": 13.93})),
            ReferenceRow("starter-code checkpoint, no training", ("starter", "starter_checkpoint"),
                         _percent({"ndtw": 25.46, "spl": 6.84, "pl": 0.64, "sr": 6.84})),
            ReferenceRow("RoBERTa, no fine-tuning", ("roberta",),
                         _percent({"ndtw": 35.39, "spl": 6.15, "pl": 7.34, "sr": 7.67})),
            ReferenceRow("RoBERTa, MLM fine-tuned on the instructions", ("roberta_ft",),
                         _percent({"ndtw": 35.56, "spl": 7.83, "pl": 7.16, "sr": 9.00})),
            ReferenceRow("aux tasks (CPC|A, PBL, GID, ADP)", ("aux",),
                         _percent({"ndtw": 36.84, "spl": 4.95, "pl": 5.36, "sr": 5.72})),
            ReferenceRow("aux tasks + RoBERTa", ("aux_roberta",),
                         _percent({"ndtw": 37.48, "spl": 7.24, "pl": 6.64, "sr": 8.61})),
        ),
        metrics=("ndtw", "spl", "pl", "sr"),
    ),
    "misra": Reference(
        name="misra",
        source=("Misra, Langford, Artzi, 'Mapping Instructions and Visual Observations to Actions with "
                "Reinforcement Learning', EMNLP 2017, results table (dev, distance error in block "
                "lengths), as quoted in shared/data/README.md"),
        split="dev",
        rows=(
            ReferenceRow("STOP", ("stop",), {"distance_error": 5.95, "distance_error_median": 5.71}),
            ReferenceRow("RANDOM", ("random",), {"distance_error": 15.3, "distance_error_median": 15.70}),
            ReferenceRow("SUPERVISED", ("supervised",),
                         {"distance_error": 4.65, "distance_error_median": 4.45}),
            ReferenceRow("REINFORCE", ("reinforce",),
                         {"distance_error": 5.57, "distance_error_median": 5.29}),
            ReferenceRow("DQN", ("dqn",), {"distance_error": 6.04, "distance_error_median": 5.78}),
            ReferenceRow("contextual bandit (shaped reward)", ("bandit", "contextual_bandit"),
                         {"distance_error": 3.60, "distance_error_median": 3.09}),
            ReferenceRow("demonstrations", ("demonstrations", "demonstration", "expert"),
                         {"distance_error": 0.35, "distance_error_median": 0.30}),
        ),
        metrics=("distance_error", "distance_error_median"),
    ),
}


# --------------------------------------------------------------------------- statistics

def _t_two_sided_mass(t: float, dof: int) -> float:
    """P(|T| <= t) for Student's t with integer dof, by the finite series of Abramowitz & Stegun
    26.7.3-4, so the CI needs no scipy and is exact for the small seed counts sweeps use."""
    theta = math.atan(t / math.sqrt(dof))
    c2 = math.cos(theta) ** 2
    if dof % 2 == 1:
        total, term = 0.0, math.cos(theta)
        for k in range(1, (dof - 1) // 2 + 1):
            total += term
            term *= c2 * (2 * k) / (2 * k + 1)
        return 2.0 / math.pi * (theta + math.sin(theta) * total)
    total, term = 0.0, 1.0
    for k in range(1, dof // 2 + 1):
        total += term
        term *= c2 * (2 * k - 1) / (2 * k)
    return math.sin(theta) * total


def t_critical(dof: int, confidence: float = 0.95) -> float:
    """Two-sided Student-t critical value: the half-width multiplier of a mean's CI."""
    if dof < 1:
        raise ValueError("a t interval needs at least 2 samples")
    lo, hi = 0.0, 1.0
    while _t_two_sided_mass(hi, dof) < confidence:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _t_two_sided_mass(mid, dof) < confidence:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-13 * hi:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Stat:
    """Mean over seeds and the 95 % CI half-width (None with one seed: no interval to give)."""

    mean: float
    ci: float | None
    n: int

    @classmethod
    def of(cls, values: Sequence[float]) -> Stat:
        n = len(values)
        mean = math.fsum(values) / n
        if n < 2:
            return cls(mean, None, n)
        return cls(mean, t_critical(n - 1) * statistics.stdev(values) / math.sqrt(n), n)


# --------------------------------------------------------------------------- runs

@dataclass
class Run:
    path: Path
    status: str
    error: str | None
    choices: dict[str, Any]
    overrides: list[str]
    seed: int | None
    splits: dict[str, dict[str, float]]
    eval_splits: list[str]
    table_metrics: list[str]

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def failure(self) -> str:
        if self.status == "running":
            return "no final results (still running, or killed)"
        first = (self.error or f"status {self.status!r}").strip().splitlines()
        return first[0][:200] if first else f"status {self.status!r}"


def _load_run(path: Path) -> Run:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: unreadable results file ({exc})") from None
    if not isinstance(record, dict) or "status" not in record:
        raise UserError(f"{path}: not a vln results file (no 'status')")
    status = str(record["status"])
    splits = record.get("splits") or {}
    if status == "ok" and (not isinstance(splits, dict) or not splits):
        raise UserError(f"{path}: status ok but no 'splits' with metrics")
    try:
        splits = {str(s): {str(k): float(v) for k, v in m.items()} for s, m in splits.items()}
    except (AttributeError, TypeError, ValueError):
        raise UserError(f"{path}: 'splits' must map split -> metric -> number") from None
    seed = record.get("seed")
    return Run(path=path, status=status, error=record.get("error"), choices=dict(record.get("choices") or {}),
               overrides=[str(o) for o in record.get("overrides") or []],
               seed=int(seed) if seed is not None else None, splits=splits,
               eval_splits=[str(s) for s in record.get("eval_splits") or sorted(splits)],
               table_metrics=[str(m) for m in record.get("table_metrics") or []])


def find_runs(paths: Iterable[str | Path]) -> list[Run]:
    """Every ``results.json`` under the given run / sweep dirs (or given directly), each once."""
    found: dict[Path, None] = {}
    for given in paths:
        p = Path(given).expanduser()
        if not p.exists():
            raise UserError(f"no such run or sweep directory: {p}")
        hits = [p] if p.is_file() else sorted(p.rglob(RESULTS))
        if not hits:
            raise UserError(f"no {RESULTS} under {p}: not a vln run or sweep directory")
        for hit in hits:
            found.setdefault(hit.resolve(), None)
    return [_load_run(p) for p in found]


def _is_ignored(key: str) -> bool:
    return key in _IGNORED_KEYS or key.startswith(_IGNORED_PREFIXES)


def _value_text(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(sorted(str(v) for v in value)) + "]"
    return "null" if value is None else str(value)


def configuration(run: Run) -> tuple[tuple[str, str], ...]:
    """The run's identity without its seed: choices (in the order of the data flow, since
    results.json sorts its keys), then overrides not already covered by them."""
    order = {k: i for i, k in enumerate(_CHOICE_ORDER)}
    keys = sorted((k for k in run.choices if not _is_ignored(k)), key=lambda k: (order.get(k, len(order)), k))
    items = {k: _value_text(run.choices[k]) for k in keys}
    for override in run.overrides:
        key, sep, value = override.lstrip("+~").partition("=")
        key = key.strip()
        if not sep or _is_ignored(key) or key in run.choices:
            continue
        items[key] = value.strip()
    return tuple(items.items())


# --------------------------------------------------------------------------- the table

@dataclass
class Row:
    label: str
    config: dict[str, str]
    split: str | None = None  # set in the one-row-per-split layout (``split="all"``)
    runs: int = 0
    failed: int = 0
    failures: list[str] = field(default_factory=list)  # "seed N: error" for the notes
    values: dict[tuple[str, str], Stat] = field(default_factory=dict)
    reference_label: str | None = None
    reference: dict[tuple[str, str], float] = field(default_factory=dict)

    @property
    def status(self) -> str:
        if not self.runs:
            return "published"
        return f"failed ({self.failed} of {self.runs} seeds)" if self.failed else "ok"


@dataclass
class Table:
    splits: list[str]
    metrics: list[str]
    rows: list[Row]
    per_split_rows: bool  # True: a split column, one row per (configuration, split)
    scale: float = 1.0
    reference: Reference | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def columns(self) -> list[tuple[str, str]]:
        """(split, metric) of each value column; split is "" when rows carry their own split."""
        if self.per_split_rows:
            return [("", m) for m in self.metrics]
        return [(s, m) for s in self.splits for m in self.metrics]

    def reference_columns(self) -> list[tuple[str, str]]:
        if self.reference is None:
            return []
        published = {k for r in self.reference.rows for k in r.values}
        return [(s, m) for s, m in self.columns
                if m in published and (self.reference.split is None or s in ("", self.reference.split))]


def _names(run: Run) -> list[str]:
    """What a reference row may be matched on: the experiment's last path part, else the policy."""
    experiment = run.choices.get("experiment")
    if experiment:
        return [str(experiment).rsplit("/", 1)[-1]]
    policy = run.choices.get("policy")
    return [str(policy)] if policy else []


def _labels(configs: list[dict[str, str]]) -> list[str]:
    """Name rows by their experiment plus whatever differs between rows of that experiment, so the
    thesis sweep reads 'thesis/aux' rather than a dump of every choice."""
    by_experiment: dict[str, list[int]] = {}
    for i, config in enumerate(configs):
        by_experiment.setdefault(config.get("experiment", "null"), []).append(i)
    labels = [""] * len(configs)
    for experiment, members in by_experiment.items():
        keys = [k for k in dict.fromkeys(k for i in members for k in configs[i]) if k != "experiment"]
        varying = [k for k in keys if len({configs[i].get(k) for i in members}) > 1]
        for i in members:
            if experiment != "null":
                parts = [experiment] + [f"{k}={configs[i][k]}" for k in varying if k in configs[i]]
            else:
                shown = varying if len(members) > 1 else keys
                parts = [f"{k}={configs[i][k]}" for k in shown if k in configs[i] and configs[i][k] != "null"]
            labels[i] = " ".join(parts) or "(defaults)"
    return labels


def _default_split(ok_runs: list[Run]) -> str:
    """The first eval split most runs name (mixed sweeps: the majority's)."""
    firsts = [r.eval_splits[0] for r in ok_runs]
    return max(dict.fromkeys(firsts), key=firsts.count)


def _parse_list(value: str | Sequence[str] | None) -> list[str] | None:
    if value is None:
        return None
    items = value.split(",") if isinstance(value, str) else [p for v in value for p in str(v).split(",")]
    return [i.strip() for i in items if i.strip()] or None


def build_table(paths: Iterable[str | Path], metrics: str | Sequence[str] | None = None,
                split: str | Sequence[str] | None = None, sort: str | None = None,
                reference: str | None = None, scale: float = 1.0) -> Table:
    """Aggregate the runs under ``paths``.

    metrics: column metrics (default: the reference's columns where one is shown, else the runs'
    ``table_metrics``); split: one split, several
    (one column group each, the Misra layout), ``"all"`` (one row per split) or None (the runs'
    first eval split); sort: a metric, best first (``-metric`` reverses), or None (by name);
    reference: ``thesis`` or ``misra``; scale: multiplier for rates (100 = the thesis layout).
    """
    runs = find_runs(paths)
    ok_runs = [r for r in runs if r.ok]
    available_splits = list(dict.fromkeys(s for r in ok_runs for s in r.eval_splits + sorted(r.splits)))
    available_metrics = list(dict.fromkeys(m for r in ok_runs for v in r.splits.values() for m in v))

    wanted_splits = _parse_list(split)
    per_split_rows = wanted_splits == [ALL_SPLITS]
    if per_split_rows:
        splits = available_splits
    elif wanted_splits:
        splits = wanted_splits
    else:
        splits = [_default_split(ok_runs)] if ok_runs else []
    unknown = [s for s in splits if s not in available_splits]
    if unknown and ok_runs:
        raise UserError(f"split(s) {unknown} not in any finished run; available: {available_splits}")

    ref = None
    if reference is not None:
        if reference not in REFERENCES:
            raise UserError(f"unknown reference '{reference}'; available: {sorted(REFERENCES)}")
        ref = REFERENCES[reference]

    chosen = _parse_list(metrics)
    if chosen is None and ref is not None:
        chosen = [m for m in ref.metrics if m in available_metrics or not ok_runs] or None
    if chosen is None:
        chosen = list(dict.fromkeys(m for r in ok_runs for m in r.table_metrics)) or available_metrics
    unknown = [m for m in chosen if m not in available_metrics]
    if unknown and ok_runs:
        raise UserError(f"metric(s) {unknown} not in any finished run; available: {available_metrics}")

    if ref is not None and ref.split is not None and ref.split not in splits:
        raise UserError(f"the {ref.name} figures are for split '{ref.split}', not shown here "
                        f"(splits {splits}); add --split {ref.split}")

    # Group by configuration; one run per (configuration, seed), the newest if a seed was re-run.
    groups: dict[tuple[tuple[str, str], ...], dict[int | None, Run]] = {}
    notes: list[str] = []
    for run in runs:
        seeds = groups.setdefault(configuration(run), {})
        kept = seeds.get(run.seed)
        if kept is not None:
            newer = max((kept, run), key=lambda r: r.path.stat().st_mtime)
            older = run if newer is kept else kept
            notes.append(f"seed {run.seed} appears twice; using {newer.path.parent}, not {older.path.parent}")
            run = newer
        seeds[run.seed] = run
    configs = [dict(key) for key in groups]
    labels = _labels(configs)

    rows: list[Row] = []
    for label, config, seeds in zip(labels, configs, groups.values(), strict=True):
        members = sorted(seeds.values(), key=lambda r: (r.seed is None, r.seed or 0))
        failures = [f"seed {r.seed}: {r.failure()} ({r.path.parent})" for r in members if not r.ok]
        names = next((_names(r) for r in members if _names(r)), [])
        match = next((rr for rr in ref.rows if set(rr.names) & set(names)), None) if ref else None
        for row_split in (splits if per_split_rows else [None]):
            row = Row(label=label, config=config, split=row_split, runs=len(members), failed=len(failures),
                      failures=failures)
            for s in ([row_split] if per_split_rows else splits):
                col_split = "" if per_split_rows else s
                for m in chosen:
                    values = [r.splits[s][m] for r in members if r.ok and m in r.splits.get(s, {})]
                    if values:
                        row.values[(col_split, m)] = Stat.of(values)
                    if match is not None and m in match.values and (ref.split is None or s == ref.split):
                        row.reference[(col_split, m)] = match.values[m]
            if match is not None:
                row.reference_label = match.label
            rows.append(row)

    if ref is not None:
        matched = {r.reference_label for r in rows}
        for rr in ref.rows:
            if rr.label in matched:
                continue
            row = Row(label="", config={}, reference_label=rr.label)
            if per_split_rows:
                row.split = ref.split or ""
                keys = [("", m) for m in chosen]
            else:
                keys = [(s, m) for s in splits for m in chosen if ref.split is None or s == ref.split]
            row.reference = {key: rr.values[key[1]] for key in keys if key[1] in rr.values}
            rows.append(row)

    _sort(rows, sort, splits, chosen, per_split_rows)
    return Table(splits=splits, metrics=chosen, rows=rows, per_split_rows=per_split_rows, scale=float(scale),
                 reference=ref, notes=notes)


def _rank(row: Row) -> int:
    """0 measured, 1 every seed failed, 2 published only."""
    if not row.runs:
        return 2
    return 1 if row.failed == row.runs else 0


def _sort(rows: list[Row], sort: str | None, splits: list[str], metrics: list[str],
          per_split_rows: bool) -> None:
    """Measured rows first (best first by ``sort``, else by name), rows whose every seed failed
    after them, published-only rows last in the order of the publication (the sort is stable)."""
    if sort is None:
        rows.sort(key=lambda r: (_rank(r), r.label, r.split or ""))
        return
    reverse = sort.startswith("-")
    metric = sort.lstrip("-")
    if metric not in metrics:
        raise UserError(f"cannot sort by '{metric}': not a column; columns: {metrics}")
    column = ("", metric) if per_split_rows else (splits[0], metric)
    sign = 1.0 if metric in LOWER_IS_BETTER else -1.0
    if reverse:
        sign = -sign

    def key(row: Row) -> tuple[int, float, str, str]:
        rank = _rank(row)
        if rank == 2:
            return (rank, 0.0, "", "")
        stat = row.values.get(column)
        # A measured row missing this column goes after those that have it.
        return (rank, sign * stat.mean if stat else math.inf, row.label, row.split or "")

    rows.sort(key=key)


# --------------------------------------------------------------------------- rendering

def _scaled(table: Table, metric: str, value: float) -> float:
    return value * table.scale if metric in RATE_METRICS else value


def _decimals(table: Table, metric: str) -> int:
    return 3 if metric in RATE_METRICS and table.scale == 1.0 else 2


def _header(table: Table, split: str, metric: str, suffix: str = "") -> str:
    name = DISPLAY_NAMES.get(metric, metric) + suffix
    return f"{split} {name}" if split and len(table.splits) > 1 else name


def _cell(table: Table, key: tuple[str, str], row: Row, pm: str) -> str:
    stat = row.values.get(key)
    if stat is None:
        return "—" if row.runs else ""
    d = _decimals(table, key[1])
    text = f"{_scaled(table, key[1], stat.mean):.{d}f}"
    if stat.ci is not None:
        text += f"{pm}{_scaled(table, key[1], stat.ci):.{d}f}"
    return text


def _ref_cell(table: Table, key: tuple[str, str], row: Row) -> str:
    if key not in row.reference:
        return ""
    return f"{_scaled(table, key[1], row.reference[key]):.{_decimals(table, key[1])}f}"


def _seeds_cell(row: Row) -> str:
    if not row.runs:
        return ""
    return row.status if row.failed else str(row.runs)


def _grid(table: Table, pm: str) -> tuple[list[str], list[list[str]]]:
    """Header and body cells shared by markdown and LaTeX; measured and published side by side."""
    ref_cols = set(table.reference_columns())
    tag = f" [{table.reference.name}]" if table.reference else ""
    header = ["configuration"] + (["split"] if table.per_split_rows else []) + ["seeds"]
    if table.reference:
        header.append(f"{table.reference.name} row")
    for key in table.columns:
        header.append(_header(table, *key))
        if key in ref_cols:
            header.append(_header(table, *key, suffix=tag))
    body = []
    for row in table.rows:
        cells = [row.label] + ([row.split or ""] if table.per_split_rows else []) + [_seeds_cell(row)]
        if table.reference:
            cells.append(row.reference_label or "")
        for key in table.columns:
            cells.append(_cell(table, key, row, pm))
            if key in ref_cols:
                cells.append(_ref_cell(table, key, row))
        body.append(cells)
    return header, body


def _caption(table: Table) -> str:
    parts = []
    if not table.per_split_rows:
        parts.append(f"split {', '.join(table.splits)}")
    parts.append("mean ± 95 % CI over seeds (Student t)")
    if table.scale != 1.0:
        parts.append(f"rates ×{table.scale:g}")
    if table.reference:
        parts.append(f"[{table.reference.name}]: {table.reference.source}")
    return "; ".join(parts)


def _footnotes(table: Table) -> list[str]:
    """Why each failed seed failed (once, although split rows repeat a configuration)."""
    failures = (f"{row.label}: {f}" for row in table.rows for f in row.failures)
    return list(dict.fromkeys(failures)) + table.notes


def _text_columns(table: Table) -> int:
    """Leading left-aligned columns: configuration, [split], seeds, [reference row]."""
    return 2 + int(table.per_split_rows) + int(table.reference is not None)


def _markdown(table: Table) -> str:
    header, body = _grid(table, " ± ")

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    n_text = _text_columns(table)
    rule = "|" + "|".join(":---" if i < n_text else "---:" for i in range(len(header))) + "|"
    out = [_caption(table), "", line(header), rule]
    out += [line(cells) for cells in body]
    notes = _footnotes(table)
    if notes:
        out += ["", *[f"- {n}" for n in notes]]
    return "\n".join(out) + "\n"


_LATEX_SPECIALS = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                   "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}",
                   "|": r"\textbar{}", "—": "--", "×": r"$\times$", "±": r"$\pm$"}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIALS.get(c, c) for c in text)


def _latex(table: Table) -> str:
    header, body = _grid(table, " ± ")
    n_text = _text_columns(table)
    spec = "l" * n_text + "r" * (len(header) - n_text)
    out = [f"% {_latex_escape(_caption(table))}", f"\\begin{{tabular}}{{{spec}}}", r"\toprule",
           " & ".join(_latex_escape(h) for h in header) + r" \\", r"\midrule"]
    out += [" & ".join(_latex_escape(c) for c in cells) + r" \\" for cells in body]
    out += [r"\bottomrule", r"\end{tabular}"]
    out += [f"% {_latex_escape(n)}" for n in _footnotes(table)]
    return "\n".join(out) + "\n"


def _csv(table: Table) -> str:
    """Full-precision numbers, one column per statistic, for spreadsheets and scripts."""
    ref_cols = set(table.reference_columns())

    def name(key: tuple[str, str]) -> str:
        return f"{key[0]}/{key[1]}" if key[0] and len(table.splits) > 1 else key[1]

    # Each choice / override gets its own column too, so a spreadsheet can pivot on them.
    config_keys = list(dict.fromkeys(k for row in table.rows for k in row.config))
    header = ["configuration", *config_keys] + (["split"] if table.per_split_rows else [])
    header += ["status", "runs", "failed"]
    if table.reference:
        header.append(f"{table.reference.name}_row")
    for key in table.columns:
        header += [f"{name(key)}_mean", f"{name(key)}_ci95", f"{name(key)}_n"]
        if key in ref_cols:
            header.append(f"{name(key)}_{table.reference.name}")
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(header)
    for row in table.rows:
        cells: list[Any] = [row.label, *(row.config.get(k, "") for k in config_keys)]
        cells += [row.split or ""] if table.per_split_rows else []
        cells += [row.status, row.runs, row.failed]
        if table.reference:
            cells.append(row.reference_label or "")
        for key in table.columns:
            stat = row.values.get(key)
            if stat is None:
                cells += ["", "", 0]
            else:
                ci = "" if stat.ci is None else repr(_scaled(table, key[1], stat.ci))
                cells += [repr(_scaled(table, key[1], stat.mean)), ci, stat.n]
            if key in ref_cols:
                cells.append(repr(_scaled(table, key[1], row.reference[key])) if key in row.reference else "")
        writer.writerow(cells)
    return buf.getvalue()


def render(table: Table, fmt: str = "markdown") -> str:
    if fmt == "markdown":
        return _markdown(table)
    if fmt == "csv":
        return _csv(table)
    if fmt == "latex":
        return _latex(table)
    raise UserError(f"unknown table format '{fmt}'; available: {', '.join(FORMATS)}")


def main(argv: Sequence[str] | None = None) -> int:
    """``vln table`` (the CLI passes its arguments here); UserError goes back to the CLI."""
    parser = argparse.ArgumentParser(prog="vln table", description=(
        "Aggregate run and sweep directories into an ablation table: one row per configuration, "
        "seeds pooled into mean ± 95 % CI (Student t)."))
    parser.add_argument("paths", nargs="+", help="run dirs, sweep dirs or results.json files")
    parser.add_argument("--metrics", help="comma-separated metrics (default: the reference's columns with "
                                          "--reference, else the runs' table_metrics)")
    parser.add_argument("--split", help=f"a split, comma-separated splits (a column group each), or "
                                        f"'{ALL_SPLITS}' (one row per split); default: the first eval split")
    parser.add_argument("--sort", help="metric to sort by, best first; '-metric' reverses")
    parser.add_argument("--format", choices=FORMATS, default="markdown")
    parser.add_argument("--scale", type=float, default=1.0, help="multiply rates (SR, SPL, nDTW...) by this")
    parser.add_argument("--reference", choices=sorted(REFERENCES), help="print published figures beside")
    args = parser.parse_args(list(argv) if argv is not None else None)
    table = build_table(args.paths, metrics=args.metrics, split=args.split, sort=args.sort,
                        reference=args.reference, scale=args.scale)
    print(render(table, args.format), end="")
    return 0
