"""Does a trained agent turn the way its instruction says where its start's routes fork?

    python benchmarks/parting_choice.py CHECKPOINT [--split val_unseen] [--episodes 150] [override ...]

``goal_choice.py`` reads the answer off whole evaluation episodes, where one early wrong turn
hides every later decision and 150 episodes leave ±0.07 on SR. This asks the policy at the steps
that decide. The expert plays each episode of the split; a *fork* is the first step, on the
shortest route to another goal of the same start (within ``fork_visibility.DETOUR``), where
that goal's expert would act otherwise. Up to there both routes show the same frames. The
policy, teacher-forced along the expert's path, is scored at each fork: with the episode's own
instruction (does it take its expert's action?) and with the other goal's instruction (does it
take that goal's action, or still the own one?). An agent that goes by what it sees takes the
same action with both instructions, so the own-action share barely changes between them; the
drop between the first and the last figure is how much the words decide. Overrides are those the
checkpoint's run was started with (``env.train_houses=100`` ...).
"""

from __future__ import annotations

import platform
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def greedy_actions(policy: Any, obs: dict[str, Any], expert: Any, text: str) -> Any:
    """The policy's argmax at every step of one expert episode, teacher-forced, reading ``text``."""
    from train import teacher_forced

    return teacher_forced(policy, obs, expert, text).logits[:, 0].argmax(-1)


def main() -> None:
    import torch
    from fork_visibility import goals_by_start, on_route, other_goals
    from train import checkpoint_args, trained

    from vln.progress import progress

    args = checkpoint_args(__doc__)
    benchmark, policy = trained(args)
    env = benchmark.make_env(args.split).unwrapped
    goals = goals_by_start(env.episodes)
    count = min(args.episodes, len(env.episodes))
    hits = {"own": 0, "other": 0, "habit": 0}
    n, step_hits, steps = 0, 0, 0
    with progress(count, "expert episodes") as bar, torch.no_grad():
        for _ in range(count):
            obs, info = env.reset()
            ep = env.episode
            start = np.asarray(ep.start_position, dtype=np.float64)
            texts = goals[(ep.scene_id, tuple(ep.start_position))]
            others = other_goals(env, goals)
            frames: dict[str, list[np.ndarray]] = defaultdict(list)
            actions: list[int] = []
            forks: dict[int, tuple[int, int]] = {}  # other goal -> (step, its expert's action there)
            while True:
                for k, v in obs.items():  # all of them: the policy picks what it reads
                    if k != "instruction":
                        frames[k].append(v)
                actions.append(int(info["expert_action"]))
                for i, (goal, follower, length) in enumerate(others):
                    if i not in forks and on_route(env, start, goal, length):
                        theirs = follower.next_action(goal)
                        if theirs != actions[-1]:
                            forks[i] = (len(actions) - 1, theirs)
                obs, _, terminated, truncated, info = env.step(actions[-1])
                if terminated or truncated:
                    break
            seq = {m: torch.as_tensor(np.stack(v))[:, None] for m, v in frames.items()}
            expert = torch.tensor(actions)
            own = greedy_actions(policy, seq, expert, ep.instruction)
            step_hits += int((own == expert).sum())
            steps += len(actions)
            for i, (t, theirs) in forks.items():
                other = greedy_actions(policy, seq, expert, texts[tuple(others[i][0])][0])
                n += 1
                hits["own"] += int(own[t] == expert[t])
                hits["other"] += int(other[t] == theirs)
                hits["habit"] += int(other[t] == expert[t])
            bar.advance()
    env.close()
    print(f"# {platform.machine()}, Python {platform.python_version()}; {args.checkpoint}; "
          f"split {args.split}, {count} expert episodes, overrides {args.overrides or 'none'}")
    print(f"all steps: the expert's action {step_hits / steps:.3f} ({steps} steps)")
    share = {k: v / max(n, 1) for k, v in hits.items()}
    print(f"forks ({n}, the first step on another goal's route where its expert acts otherwise): "
          f"with the own instruction the own expert's action {share['own']:.3f}; with the other goal's "
          f"instruction its expert's action {share['other']:.3f}, the own one's {share['habit']:.3f}")


if __name__ == "__main__":
    main()
