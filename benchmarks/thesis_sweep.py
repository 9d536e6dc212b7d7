"""Wall and CPU time of the whole thesis sweep on the embedded benchmark, and the table it gives.

Runs, each through the real ``vln`` command:

1. ``vln data generate`` once, so the sweep's parallel jobs find the dataset instead of each
   generating it (timed on its own: it is a one-off cost per dataset);
2. unless ``--starter CKPT`` is given, the checkpoint the "starter-code checkpoint" row evaluates:
   ``vln run experiment=thesis/baseline seed=1000`` (a model trained before and apart from the
   sweep, as the thesis's starter checkpoint was);
3. ``vln run -m 'experiment=glob(thesis/*)' seed=...`` with the joblib launcher;
4. ``vln table SWEEP --reference thesis --scale 100``.

It prints each step's wall and CPU seconds (CPU of all the step's processes: on a shared machine the
wall time measures the neighbours too), each job's own wall time from its ``results.json``, and the
table. Extra arguments are passed to every ``vln run`` as overrides.

    nice -n 10 python benchmarks/thesis_sweep.py [--seeds 0] [--workers 2] [--out DIR] [OVERRIDES]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def step(name: str, args: list[str], env: dict[str, str], cwd: Path, check: bool = True) -> float:
    """Run ``vln ARGS``, print its wall and CPU time; returns the wall time."""
    start, cpu = time.perf_counter(), _children_cpu()
    result = subprocess.run([sys.executable, "-m", "vln.cli", *args], cwd=cwd, env=env, capture_output=True,
                            text=True)
    wall, cpu = time.perf_counter() - start, _children_cpu() - cpu
    print(f"{name}: {wall / 60:.1f} min wall, {cpu / 60:.1f} min CPU (exit {result.returncode})", flush=True)
    (cwd / f"{name}.log").write_text(result.stdout + result.stderr, encoding="utf-8")
    if check and result.returncode != 0:
        raise SystemExit(f"{name} failed ({result.returncode}); see {cwd / f'{name}.log'}:\n"
                         f"{result.stderr[-2000:]}")
    return wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0", help="comma-separated seeds (the README's table: 0)")
    parser.add_argument("--workers", type=int, default=2, help="joblib processes")
    parser.add_argument("--out", type=Path, default=Path("thesis-sweep"), help="folder for every output")
    parser.add_argument("--starter", type=Path,
                        help="checkpoint dir for the starter row (default: train one)")
    args, overrides = parser.parse_known_args()
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start; "
          f"python {platform.python_version()}; {time.strftime('%Y-%m-%d %H:%M')}", flush=True)

    step("generate", ["data", "generate", *overrides], env, out)
    starter = args.starter
    if starter is None:
        source = out / "starter-source"
        step("starter", ["run", "experiment=thesis/baseline", "seed=1000", f"hydra.run.dir={source}",
                         *overrides], env, out)
        starter = source / "checkpoints" / "final"
    env["VLN_STARTER_CHECKPOINT"] = str(Path(starter).resolve())

    sweep = out / "sweep"
    sweep_wall = step("sweep", ["run", "-m", "experiment=glob(thesis/*)", f"seed={args.seeds}",
                                "hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.workers}",
                                f"hydra.sweep.dir={sweep}", *overrides], env, out, check=False)
    print(f"\nthe sweep: {sweep_wall / 60:.1f} min for {len(args.seeds.split(','))} seed(s), "
          f"load average {os.getloadavg()[0]:.1f} at the end\n")
    print("| job | experiment | seed | status | wall min |\n|---|---|---:|---|---:|")
    for results in sorted(sweep.glob("*/results.json"), key=lambda p: int(p.parent.name)):
        record = json.loads(results.read_text(encoding="utf-8"))
        print(f"| {results.parent.name} | {record['choices'].get('experiment')} | {record.get('seed')} | "
              f"{record['status']} | {record.get('wall_time_s', 0) / 60:.1f} |")
    print()
    table = subprocess.run([sys.executable, "-m", "vln.cli", "table", str(sweep), "--reference", "thesis",
                            "--scale", "100"], env=env, capture_output=True, text=True)
    print(table.stdout or table.stderr)


if __name__ == "__main__":
    main()
