"""``vln plot RUN_DIR``: training and auxiliary-loss curves of a run as PNG files in RUN_DIR/plots/.

Reads ``RUN_DIR/metrics.jsonl``, one JSON object per line, ``{"step": int, <key>: float, ...}``
(lines may carry different keys; a torn last line from a killed run is skipped). Key convention,
shared with the trainers and ``vln.plugins.auxtasks.objective``:

  ``loss/task``, ``loss/aux``, ``loss/total``   the training objective and its parts
  ``aux/<task>``                               an auxiliary task's unweighted loss
  ``aux/<task>/<sub>``                         what the task logs beside it (e.g. ``aux/adp/marginal_kl``)
  ``fusion/entropy``, ``fusion/weight/<task>``  attention fusion of per-task beliefs
  ``eval/<split>/<metric>``                    evaluation metrics (``vln.experiment`` logs them)
  anything else                                drawn in its own panel of the training figure

Figures: ``aux_losses.png`` (one panel per aux task vs update, the thesis's Figure 6.2),
``training.png``, and when present ``eval.png`` and ``fusion.png``. Subsampled aux losses are noisy,
so each loss curve is drawn raw (faint) and as a running mean (``--window``; default ~1/20 of the
points); other series are drawn as logged.
matplotlib is imported here only, with the Agg canvas and no pyplot state, so plotting works
without a display and in threads.
"""

from __future__ import annotations

import argparse
import io
import json
import math
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from vln.errors import UserError
from vln.io import atomic_write_bytes

METRICS = "metrics.jsonl"
PLOTS = "plots"
Series = dict[str, list[tuple[int, float]]]
SMOOTHED = ("aux/", "loss/")  # noisy per-update losses; counters and eval points are drawn raw


def read_metrics(path: Path) -> Series:
    """key -> [(step, value)] of every finite number logged, in file order."""
    if not path.is_file():
        raise UserError(f"{path}: no metrics file (is this a run directory?)")
    lines = path.read_text(encoding="utf-8").splitlines()
    series: Series = defaultdict(list)
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines):  # torn by a killed run
                continue
            raise UserError(f"{path}:{number}: not a JSON object") from None
        if not isinstance(record, dict) or not isinstance(record.get("step"), int):
            raise UserError(f"{path}:{number}: each line needs an integer 'step'")
        for key, value in record.items():
            if key != "step" and _finite(value):
                series[key].append((record["step"], float(value)))
    return dict(series)


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def running_mean(values: Sequence[float], window: int) -> list[float]:
    """Trailing mean over up to ``window`` points, so the curve starts where the data starts."""
    out, total = [], 0.0
    for i, value in enumerate(values):
        total += value
        if i >= window:
            total -= values[i - window]
        out.append(total / min(i + 1, window))
    return out


def _panels(title: str, panels: dict[str, dict[str, list[tuple[int, float]]]], window: int | None,
            path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    columns = min(3, len(panels))
    rows = math.ceil(len(panels) / columns)
    figure = Figure(figsize=(5 * columns, 3.4 * rows))
    FigureCanvasAgg(figure)
    figure.suptitle(title)
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for ax, (name, lines) in zip(axes, panels.items(), strict=False):
        for index, (label, points) in enumerate(lines.items()):
            steps = [s for s, _ in points]
            values = [v for _, v in points]
            color = f"C{index}"
            style = ("-" if index == 0 else "--") + ("o" if len(values) <= 10 else "")
            size = (window or max(1, len(values) // 20)) if label.startswith(SMOOTHED) else 1
            if size > 1:
                ax.plot(steps, values, style, color=color, alpha=0.25, linewidth=0.8)
                ax.plot(steps, running_mean(values, size), style, color=color, label=label)
            else:
                ax.plot(steps, values, style, color=color, label=label)
        ax.set_title(name)
        ax.set_xlabel("update")
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="upper right")
    for ax in axes[len(panels):]:
        ax.set_visible(False)
    # Fixed margins: a layout engine (constrained / tight) doubles the drawing time.
    height = 3.4 * rows
    figure.subplots_adjust(left=0.08 / columns + 0.02, right=0.98, bottom=0.55 / height,
                           top=1 - 0.8 / height, wspace=0.25, hspace=0.5)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    return atomic_write_bytes(path, buffer.getvalue())


def plot_run(run_dir: Path, window: int | None = None) -> list[Path]:
    """Write the figures the run's metrics allow; returns their paths."""
    run_dir = Path(run_dir)
    series = read_metrics(run_dir / METRICS)
    if not series:
        raise UserError(f"{run_dir / METRICS}: no numeric metrics to plot")
    out_dir = run_dir / PLOTS
    aux: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(dict)
    evals: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(dict)
    fusion: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(dict)
    training: dict[str, dict[str, list[tuple[int, float]]]] = defaultdict(dict)
    for key in sorted(series, key=lambda k: (k.count("/"), k)):  # a task's loss before its sub-keys
        parts = key.split("/")
        if parts[0] == "aux" and len(parts) >= 2:
            aux[parts[1]][key] = series[key]
        elif parts[0] == "eval" and len(parts) == 3:
            evals[parts[2]][parts[1]] = series[key]
        elif parts[0] == "fusion":
            fusion["entropy" if parts[1:] == ["entropy"] else "weights"][key] = series[key]
        elif parts[0] == "loss":
            training["loss"][key] = series[key]
        else:
            training[key][key] = series[key]
    written = []
    if aux:
        written.append(_panels("Auxiliary losses", aux, window, out_dir / "aux_losses.png"))
    if training:
        training = {"loss": training.pop("loss"), **training} if "loss" in training else training
        written.append(_panels("Training", training, window, out_dir / "training.png"))
    if evals:
        written.append(_panels("Evaluation", evals, window, out_dir / "eval.png"))
    if fusion:
        written.append(_panels("Belief fusion", fusion, window, out_dir / "fusion.png"))
    return written


def main(argv: Sequence[str] | None = None) -> list[Path]:
    parser = argparse.ArgumentParser(prog="vln plot", description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path, help="a run directory holding metrics.jsonl")
    parser.add_argument("--window", type=int, default=None,
                        help="running-mean window in points (default: about 1/20 of the points)")
    args = parser.parse_args(argv)
    if args.window is not None and args.window < 1:
        raise UserError(f"--window must be >= 1, got {args.window}")
    written = plot_run(args.run_dir, args.window)
    for path in written:
        print(path)
    return written
