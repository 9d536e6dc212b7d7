"""The expert on the default rooms benchmark: success, length and how often it turns.

    python benchmarks/expert.py [--episodes 150] [--split train] [--tolerances 0.5 1.0] [overrides...]

Plays ``--episodes`` episodes of the split with the environment's expert (``expert_action``) for
each forward tolerance (``ShortestPathFollower.forward_tolerance``, in turns: the heading error
within which it steps forward; 1 is habitat's and the default, 0.5 the first one here), side by
side on the same episodes. An imitation agent learns these actions, so the share of turns and of inflections
(an action unlike the one before, what inflection weighting up-weights) is what it has to predict.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections import Counter

from train import build, compose


def play(benchmark: object, split: str, episodes: int, tolerance: float) -> dict[str, float]:
    env = benchmark.make_env(split).unwrapped
    actions: Counter[int] = Counter()
    inflections = steps = 0
    metrics: Counter[str] = Counter()
    start = time.perf_counter()
    for _ in range(episodes):
        _, info = env.reset()
        env.follower.forward_tolerance = tolerance  # the follower is rebuilt with each scene
        info["expert_action"] = env.follower.next_action(env.goal)
        taken: list[int] = []
        while True:
            taken.append(info["expert_action"])
            _, _, terminated, truncated, info = env.step(taken[-1])
            if terminated or truncated:
                break
        actions.update(taken)
        steps += len(taken)
        inflections += sum(a != b for a, b in zip(taken, taken[1:], strict=False))
        metrics.update({k: info["metrics"][k] for k in ("sr", "spl", "ndtw", "ne")})
    env.close()
    return {
        "tolerance": tolerance,
        "episodes": episodes,
        **{k: round(v / episodes, 3) for k, v in metrics.items()},
        "steps_per_episode": round(steps / episodes, 1),
        "turn_share": round((actions[2] + actions[3]) / steps, 3),
        "inflection_share": round(inflections / steps, 3),
        "seconds": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--split", default="train")
    p.add_argument("--tolerances", type=float, nargs="+", default=[0.5, 1.0])
    p.add_argument("overrides", nargs="*")
    a = p.parse_args()
    benchmark, _ = build(compose(a.overrides))
    rows = [play(benchmark, a.split, a.episodes, t) for t in a.tolerances]
    machine = {"machine": platform.machine(), "python": platform.python_version()}
    print(json.dumps({**machine, "rows": rows}, indent=1))
    base = rows[0]
    for r in rows[1:]:
        ratios = ", ".join(
            f"{name} x{r[key] / base[key]:.2f}"
            for name, key in (
                ("steps", "steps_per_episode"),
                ("turns", "turn_share"),
                ("inflections", "inflection_share"),
            )
        )
        print(f"tolerance {r['tolerance']} / {base['tolerance']}: {ratios}")


if __name__ == "__main__":
    main()
