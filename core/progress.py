"""Progress for long loops: a rich bar on a terminal, periodic plain lines in logs and CI."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

log = logging.getLogger("vln")


class _Plain:
    """Writes a line at most every ``interval`` seconds so logs stay readable under Hydra/Slurm."""

    def __init__(self, total: int | None, description: str, interval: float = 10.0) -> None:
        self.total, self.description, self.interval = total, description, interval
        self.done = 0
        self.fields: dict[str, Any] = {}
        self._start = self._last = time.monotonic()

    def advance(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if now - self._last >= self.interval or (self.total is not None and self.done >= self.total):
            self._last = now
            self._emit(now)

    def set(self, **fields: Any) -> None:
        self.fields.update(fields)

    def _emit(self, now: float) -> None:
        of = f"/{self.total}" if self.total is not None else ""
        extra = " ".join(f"{k}={_fmt(v)}" for k, v in self.fields.items())
        log.info("%s: %d%s (%.0fs) %s", self.description, self.done, of, now - self._start, extra)


class _Rich:
    def __init__(self, bar: Any, task: Any) -> None:
        self._bar, self._task = bar, task

    def advance(self, n: int = 1) -> None:
        self._bar.advance(self._task, n)

    def set(self, **fields: Any) -> None:
        self._bar.update(self._task, info=" ".join(f"{k}={_fmt(v)}" for k, v in fields.items()))


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


@contextmanager
def progress(total: int | None, description: str) -> Iterator[Any]:
    if not sys.stderr.isatty():
        yield _Plain(total, description)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeRemainingColumn(), TextColumn("{task.fields[info]}"), transient=False) as bar:
        yield _Rich(bar, bar.add_task(description, total=total, info=""))
