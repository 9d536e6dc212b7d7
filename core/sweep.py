"""A Hydra callback that writes ``summary.json`` in a sweep dir: which jobs ran, which failed.

It reads each job's ``results.json``, so it works whichever launcher ran the jobs (the jobs may run
in other processes or on other machines sharing the file system).
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from vln.io import atomic_write_json

log = logging.getLogger("vln")
SUMMARY = "summary.json"
_last: dict[str, int] = {}


def summarise(sweep_dir: Path) -> dict[str, Any]:
    jobs = []
    for results in sorted(Path(sweep_dir).rglob("results.json")):
        try:
            record = json.loads(results.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            record = {"status": "failed", "error": f"unreadable results.json: {exc}"}
        jobs.append({"run_dir": str(results.parent.relative_to(sweep_dir)), "status": record.get("status"),
                     "overrides": record.get("overrides", []), "error": record.get("error")})
    failed = [j for j in jobs if j["status"] != "ok"]
    return {"jobs": jobs, "num_jobs": len(jobs), "num_failed": len(failed)}


class SweepSummary(Callback):
    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        summary = summarise(sweep_dir)
        atomic_write_json(sweep_dir / SUMMARY, summary)
        _last["num_failed"] = summary["num_failed"]
        for job in summary["jobs"]:
            if job["status"] != "ok":
                log.error("job %s failed: %s", job["run_dir"], job["error"])


def last_failures() -> int:
    """Failed jobs of the sweep this process last finished (0 if none ran)."""
    return _last.get("num_failed", 0)
