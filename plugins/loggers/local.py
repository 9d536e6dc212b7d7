"""JSONL while running (a killed run keeps every line), CSV beside it at the end for spreadsheets."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

from vln.io import append_jsonl, atomic_write_json, atomic_write_text, read_jsonl


class LocalLogger:
    def __init__(self, path: Path) -> None:
        self.path = path
        self.artifacts: list[dict[str, str]] = []

    def log_config(self, config: dict[str, Any]) -> None:
        atomic_write_json(self.path.with_name("config.json"), config)

    def log_metrics(self, step: int, metrics: dict[str, float]) -> None:
        append_jsonl(self.path, {"step": step, **metrics})

    def log_artifact(self, path: Path, name: str | None = None) -> None:
        self.artifacts.append({"name": name or Path(path).name, "path": str(path)})
        atomic_write_json(self.path.with_name("artifacts.json"), self.artifacts)

    def finish(self) -> None:
        if not self.path.exists():
            return
        records = read_jsonl(self.path)
        columns = list(dict.fromkeys(k for r in records for k in r))
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=columns)
        writer.writeheader()
        writer.writerows(records)
        atomic_write_text(self.path.with_suffix(".csv"), out.getvalue())
