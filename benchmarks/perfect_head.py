"""What would a CMA agent score if its room head were never wrong? An upper bound on fixing the head.

    python benchmarks/perfect_head.py --give next [cells] -- vln eval overrides...
    python benchmarks/perfect_head.py --give next cells -- checkpoint=RUN/checkpoints/final \
        'eval.splits=[val_unseen]' hydra.run.dir=/tmp/perfect

Runs ``vln eval`` with the room labels (``vln.plugins.envs.rooms.labels.RoomLabels``) on every
split, not only the training one, and puts them in place of the head's answers: ``next``, the
type of the next room on the way to the goal at every step (the head's ``next_type``, so its
per-cell ``p_next`` too); ``cells``, each cell's share of every room type (its ``room_types``
logits, so ``p_goal`` and the shares the first GRU reads). The policy is the checkpoint's, not
retrained: how much of its shortfall the head's mistakes explain, and how much is the policy's way
of acting on the head. Read the run dir with ``benchmarks/goal_choice.py`` and ``vln table``.
The patches live here, not in the policy: evaluation must never see a label.
"""

from __future__ import annotations

import argparse
from typing import Any

import torch
import torch.nn.functional as F

from vln import cli
from vln.plugins.envs.rooms.benchmark import RoomsBenchmark
from vln.plugins.envs.rooms.labels import RoomLabels
from vln.plugins.policies.cma import CMAPolicy
from vln.plugins.policies.room_head import RoomHead


def patch(give: set[str]) -> None:
    """Label every split's frames and let the head answer from the labels of the current step."""
    labels: dict[str, torch.Tensor] = {}
    make_env, forward, head, head_next = (RoomsBenchmark.make_env, CMAPolicy._forward, RoomHead.forward,
                                          RoomHead.next)

    def labelled_env(self: RoomsBenchmark, split: str, **kwargs: Any) -> Any:
        env = make_env(self, split, **kwargs)
        return env if split == self.train_split else RoomLabels(env, self.room_label_grid)

    def keep_labels(self: CMAPolicy, obs: dict[str, torch.Tensor], *args: Any, **kwargs: Any) -> Any:
        labels.update({k: obs[k] for k in ("next_type", "room_types")})
        return forward(self, obs, *args, **kwargs)

    def true_cells(self: RoomHead, *args: Any) -> dict[str, torch.Tensor]:
        out = head(self, *args)
        shares = labels["room_types"].flatten(-3, -2).float()  # (T, B, cells, K + 1)
        out["room_types"] = torch.log(shares + 1e-4)
        out["p_goal"] = self.chance(shares, out["goal_type"][None])
        return out

    def true_next(self: RoomHead, words: torch.Tensor, cell_logits: torch.Tensor) -> dict[str, torch.Tensor]:
        out = head_next(self, words, cell_logits)
        logits = F.one_hot(labels["next_type"].long(), self.num_types).float() * 20.0 - 10.0
        return {**out, "next_type": logits, "p_next": self.chance(cell_logits.softmax(-1), logits)}

    RoomsBenchmark.make_env = labelled_env
    CMAPolicy._forward = keep_labels
    if "cells" in give:
        RoomHead.forward = true_cells
    if "next" in give:
        RoomHead.next = true_next


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--give", nargs="+", choices=["next", "cells"], required=True)
    parser.add_argument("overrides", nargs="*", help="vln eval's overrides (after --)")
    args = parser.parse_args()
    patch(set(args.give))
    cli.main(["eval", *args.overrides])


if __name__ == "__main__":
    main()
