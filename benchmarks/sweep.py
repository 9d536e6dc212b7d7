"""Wall time of one sweep run by 1 and by 2 joblib workers (``hydra/launcher=joblib``).

The sweep is ``--jobs`` runs differing only in the seed; each job is pinned to one torch thread so
that two workers use the two cores instead of fighting over them. Two workloads:

* ``toy`` (default): the corridor toy plugin of the tests (``tests/toy_plugin.py``, registered
  through ``VLN_PLUGINS``) training ``--updates`` behaviour-cloning steps; start-up (imports, plugin
  load, Hydra composition) is a large share of each job, as for short real jobs.
* ``rooms``: the default CMA + DAgger on a tiny generated rooms dataset (2 houses), a real job.

With one worker joblib runs the jobs one after the other inside the launching process (its
sequential backend), so Python, torch and the plugins are imported once; two workers are two fresh
processes that import them each. Short jobs therefore gain less than 2x from a second core.

    python benchmarks/sweep.py [--workload toy|rooms] [--jobs 4] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOY = ["env=corridor", "policy=linear", "trainer=oneloop", "~encoder", "~visual"]
ROOMS = ["env=rooms", "env.train_houses=2", "env.val_unseen_houses=1", "env.test_houses=1",
         "env.train_episodes=24", "env.val_seen_episodes=4", "env.val_unseen_episodes=4",
         "env.test_episodes=4", "env.workers=1", "trainer=dagger", "trainer.iterations=1",
         "trainer.update_size=8", "trainer.epochs=1", "eval.max_episodes=4", "eval.splits=[val_seen]"]


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def sweep_seconds(workload: list[str], jobs: int, workers: int, data_dir: Path) -> tuple[float, float]:
    """Wall and CPU seconds of ``vln run -m`` over ``jobs`` seeds with ``workers`` joblib processes.

    CPU time (all processes of the sweep) tells a sweep slowed by other users of the machine from
    one that cannot use a second core.
    """
    with tempfile.TemporaryDirectory(prefix="vln-sweep-bench-") as tmp:
        env = {**os.environ, "WANDB_MODE": "disabled", "VLN_DATA_DIR": str(data_dir),
               "VLN_CACHE_DIR": str(Path(tmp) / "cache"), "VLN_PLUGINS": "toy_plugin", "OMP_NUM_THREADS": "1",
               "PYTHONPATH": os.pathsep.join([str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])}
        seeds = ",".join(str(s) for s in range(jobs))
        cmd = [sys.executable, "-m", "vln", "run", "-m", *workload, f"seed={seeds}", "num_threads=1",
               "hydra/launcher=joblib", f"hydra.launcher.n_jobs={workers}", f"hydra.sweep.dir={tmp}/sweep"]
        start, cpu = time.perf_counter(), _children_cpu()
        result = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        seconds, cpu = time.perf_counter() - start, _children_cpu() - cpu
        if result.returncode != 0:
            raise SystemExit(f"sweep failed ({result.returncode}):\n{result.stderr[-3000:]}")
        summary = json.loads((Path(tmp) / "sweep" / "summary.json").read_text())
        if summary["num_jobs"] != jobs or summary["num_failed"]:
            raise SystemExit(f"sweep incomplete: {summary}")
        return seconds, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workload", choices=("toy", "rooms"), default="toy")
    parser.add_argument("--jobs", type=int, default=4)
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--updates", type=int, default=3000, help="toy: training updates per job")
    parser.add_argument("--data-dir", type=Path, default=Path("~/.cache/vln/bench-data").expanduser())
    args = parser.parse_args()
    workload = [*TOY, f"trainer.updates={args.updates}"] if args.workload == "toy" else ROOMS
    if args.workload == "rooms":  # generate the dataset once, outside the timed sweeps
        sweep_seconds(workload, 1, 1, args.data_dir)
    print(f"# {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start; "
          f"workload {args.workload}, {args.jobs} jobs")
    times = {n: sweep_seconds(workload, args.jobs, n, args.data_dir) for n in args.workers}
    first = times[args.workers[0]][0]
    print("| joblib workers | sweep wall s | CPU s (all processes) | wall per job s | speed-up |")
    print("|---:|---:|---:|---:|---:|")
    for n, (seconds, cpu) in times.items():
        print(f"| {n} | {seconds:.1f} | {cpu:.1f} | {seconds / args.jobs:.1f} | {first / seconds:.2f}x |")
    print(f"# load average {os.getloadavg()[0]:.1f} at end")


if __name__ == "__main__":
    main()
