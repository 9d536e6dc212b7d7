"""How well does a trained CMA's room head see room types in houses it never trained in?

    python benchmarks/room_head.py CHECKPOINT [--split val_unseen] [--episodes 150] [override ...]

The expert plays each episode of the split with the room labels the training split carries
(``vln.plugins.envs.rooms.labels.RoomLabels``, put on the evaluation split here only to score).
The checkpoint's room head (``policy.room_head``) is scored on every frame: the share of cells
mostly (> 1/2) of one class whose most likely class is that one; the share of episodes whose
goal-room type it names; the AUC of its ``p_goal`` at telling cells mostly of the goal's room
type from the others; and, for a head with ``next_room``, the share of steps at which the policy
names the type of the next room on the way (the label ``next_type``); for one with
``first_turn``, the share of episodes whose first turn it names from the words (``first_turn``);
for one with ``goal_object``, the AUC of its ``p_object`` at telling cells that show the goal's
object (a tenth of the cell or more, the label ``goal_object``) from the others.
Overrides are those the checkpoint's run was started with.
"""

from __future__ import annotations

import platform
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    import torch
    from room_match import auc
    from train import checkpoint_args, teacher_forced, trained

    from vln.errors import UserError
    from vln.plugins.envs.rooms.labels import RoomLabels
    from vln.progress import progress

    args = checkpoint_args(__doc__)
    benchmark, policy = trained(args)
    if getattr(policy, "room_head", None) is None:
        raise UserError(f"{args.checkpoint}: the policy of this config has no room head (policy.room_head)")
    env = RoomLabels(benchmark.make_env(args.split), benchmark.room_label_grid)
    count = min(args.episodes, len(env.unwrapped.episodes))
    cell_hits, cells, goal_hits, next_hits, turn_hits, steps, scores, labels = 0, 0, 0, 0, 0, 0, [], []
    object_scores, object_labels = [], []
    with progress(count, "expert episodes") as bar, torch.no_grad():
        for _ in range(count):
            obs, info = env.reset()
            frames: dict[str, list[np.ndarray]] = defaultdict(list)
            shares, actions, next_types = [], [], []
            while True:
                for k, v in obs.items():  # all of them: the policy picks what it reads
                    if k != "instruction":
                        frames[k].append(v)
                shares.append(obs["room_types"].reshape(-1, obs["room_types"].shape[-1]))
                next_types.append(int(obs["next_type"]))
                actions.append(int(info["expert_action"]))
                obs, _, terminated, truncated, info = env.step(actions[-1])
                if terminated or truncated:
                    break
            target = np.stack(shares)  # (T, cells, K + 1)
            seen = {m: torch.as_tensor(np.stack(v))[:, None] for m, v in frames.items()}
            text = env.unwrapped.episode.instruction
            out = teacher_forced(policy, seen, torch.tensor(actions), text).extras
            if "next_type" in out:
                next_hits += int((out["next_type"][:, 0].argmax(-1).numpy() == np.array(next_types)).sum())
            steps += len(actions)
            predicted = out["room_types"][:, 0].argmax(-1).numpy()
            clear = target.max(-1) > 0.5
            cell_hits += int((predicted == target.argmax(-1))[clear].sum())
            cells += int(clear.sum())
            goal = int(obs["goal_type"])
            goal_hits += int(int(out["goal_type"][0].argmax()) == goal)
            if "first_turn" in out:
                turn_hits += int(int(out["first_turn"][0].argmax()) == int(obs["first_turn"]))
            if "p_object" in out:
                object_scores.append(out["p_object"][:, 0].flatten().numpy())
                shown = np.stack(frames["goal_object"]).reshape(len(actions), -1)
                object_labels.append(shown.flatten() >= 0.1)
            scores.append(out["p_goal"][:, 0].flatten().numpy())
            labels.append(target[..., goal].flatten() > 0.5)
            bar.advance()
    env.close()
    print(f"# {platform.machine()}, Python {platform.python_version()}; {args.checkpoint}; "
          f"split {args.split}, {count} expert episodes, overrides {args.overrides or 'none'}")
    print(f"cells of one class ({cells}): its room type named {cell_hits / max(cells, 1):.3f}; "
          f"goal room type named in {goal_hits / count:.3f} of episodes; "
          f"p_goal AUC for cells of the goal's room type {auc(*_joined(scores, labels)):.3f}"
          + (f"; next room's type named at {next_hits / steps:.3f} of {steps} steps"
             if policy.room_head.next_type is not None else "")
          + (f"; first turn named in {turn_hits / count:.3f} of episodes"
             if policy.room_head.first_turn is not None else "")
          + (f"; p_object AUC for cells showing the goal's object "
             f"{auc(*_joined(object_scores, object_labels)):.3f}" if object_scores else ""))


def _joined(scores: list[np.ndarray], labels: list[np.ndarray]) -> tuple[Any, Any]:
    """The episodes' scores and labels as the two tensors ``auc`` takes."""
    import torch

    return torch.from_numpy(np.concatenate(scores)), torch.from_numpy(np.concatenate(labels))


if __name__ == "__main__":
    main()
