"""Wall time of `vln --help` and `vln plugins` (they must not import torch or transformers),
beside `python -c "import torch"` for scale. Median of N fresh processes.

    python benchmarks/cli_startup.py [N]
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time


def wall(args: list[str], n: int) -> float:
    times = []
    for _ in range(n):
        start = time.perf_counter()
        subprocess.run(args, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 5
    rows = {
        "vln --help": wall([sys.executable, "-m", "vln.cli", "--help"], n),
        "vln plugins": wall([sys.executable, "-m", "vln.cli", "plugins"], n),
        "python -c 'import torch'": wall([sys.executable, "-c", "import torch"], n),
        "python -c 'import transformers'": wall([sys.executable, "-c", "import transformers"], n),
    }
    base = rows["vln plugins"]
    print(f"| command | median wall time (s), n={n} | × vln plugins |\n|---|---|---|")
    for name, t in rows.items():
        print(f"| `{name}` | {t:.3f} | {t / base:.1f} |")


if __name__ == "__main__":
    main()
