"""Can a frame of an unseen house show the room an instruction names? A word–cell matcher, trained apart.

    python benchmarks/room_match.py [--train-episodes 600] [--epochs 6] [--seed 0] [override ...]

README, Agents, finds that the default agent walks to a goal of its start but picks which one at
about chance; given where the goal room is in view (a privileged map, docs/agents.md, "The goal
room in view") the same schedule reaches several times its SR. So the question is whether the
words and a 64x64 frame say where the named room is. The expert plays training and
``val_unseen`` episodes; at each step the box renderer (``BoxRenderer.box_ids``: each box of a
generated house belongs to one room) gives, for each cell of a 4x4 grid over the RGB frame, the
share of its pixels that show the room the episode's goal is in. Then a small model learns that
map from the frame and the instruction: VLN-CE's SimpleCNN over the RGB frame, learned word
embeddings and a BiLSTM over the instruction pooled by a learned query, and a bilinear score of
the pooled words with each cell plus a vision-only term; binary cross-entropy against the share,
Adam 1e-3, batches of 64 frames. The same model with the words zeroed is the control: what vision
alone can tell (the goal room is often simply the room ahead). Printed after each epoch, on
``val_unseen``: the AUC of telling cells that are mostly (> 1/2) the goal room from the rest, the
same for whole frames (their best cell), and how much the map changes when each episode gets
another goal's instruction of the same start. Overrides are ``vln run``'s (``env.train_houses=100``
...).
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

GRID = 4
MOSTLY = 0.5


def cell_shares(mask: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    return mask.reshape(GRID, h // GRID, GRID, w // GRID).mean((1, 3))


def collect(benchmark: Any, split: str, count: int) -> dict[str, Any]:
    """Expert frames of the split's first ``count`` episodes, their goal-room cell shares, and for
    each episode its instruction and another goal's instruction of the same start."""
    from fork_visibility import goals_by_start, house_rooms

    from vln.progress import progress

    env = benchmark.make_env(split).unwrapped
    goals = goals_by_start(env.episodes)
    count = min(count, len(env.episodes))
    houses: dict[str, tuple[Any, np.ndarray]] = {}
    rgb, shares, episode, own, other = [], [], [], [], []
    with progress(count, f"expert episodes ({split})") as bar:
        for k in range(count):
            obs, info = env.reset()
            ep, sim = env.episode, env.sim
            house, box_room = house_rooms(sim.scene.spec.path, houses)
            goal_room = int(house.room_at(np.asarray(ep.goal_position))[0])
            texts = goals[(ep.scene_id, tuple(ep.start_position))]
            others = [t for g, ts in texts.items() if g != tuple(ep.goal_position) for t in ts]
            own.append(ep.instruction)
            other.append(others[k % len(others)] if others else ep.instruction)
            while True:
                ids = sim.scene.renderer.box.box_ids(sim.eye, sim.state.heading, sim.sensors.rgb_camera)
                in_goal = (ids >= 0) & (box_room[np.maximum(ids, 0)] == goal_room)
                rgb.append(obs["rgb"])
                shares.append(cell_shares(in_goal).reshape(-1))
                episode.append(k)
                obs, _, terminated, truncated, info = env.step(info["expert_action"])
                if terminated or truncated:
                    break
            bar.advance()
    env.close()
    return {"rgb": np.stack(rgb), "shares": np.stack(shares).astype(np.float32),
            "episode": np.asarray(episode), "own": own, "other": other}


def auc(score: Any, label: Any) -> float:
    """Probability that a random positive scores above a random negative (ties count half): the
    Mann–Whitney U of the two groups over the number of pairs."""
    from scipy.stats import mannwhitneyu

    pos, neg = score[label].numpy(), score[~label].numpy()
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    return float(mannwhitneyu(pos, neg).statistic / (len(pos) * len(neg)))


def build_matcher(vocabulary: int, blank: bool) -> Any:
    import torch
    from torch import nn

    from vln.plugins.encoders.visual import SimpleCNN

    class Matcher(nn.Module):
        def __init__(self, size: int = 64) -> None:
            super().__init__()
            self.cnn = SimpleCNN(3, (32, 64, size))
            self.position = nn.Parameter(torch.randn(GRID * GRID, size) * 0.1)
            self.embedding = nn.Embedding(vocabulary, 50, padding_idx=0)
            self.lstm = nn.LSTM(50, 64, batch_first=True, bidirectional=True)
            self.query = nn.Parameter(torch.randn(128) * 0.1)
            self.words = nn.Linear(128, size)
            self.cells = nn.Linear(size, size)
            self.vision = nn.Linear(size, 1)
            self.scale = size ** -0.5

        def forward(self, rgb: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
            maps = nn.functional.adaptive_avg_pool2d(self.cnn(rgb.permute(0, 3, 1, 2).float() / 255.0), GRID)
            cells = maps.flatten(2).transpose(1, 2) + self.position
            states, _ = self.lstm(self.embedding(tokens))
            weights = (states @ self.query).masked_fill(tokens == 0, -1e9).softmax(-1)
            words = self.words((weights.unsqueeze(-1) * states).sum(1))
            if blank:
                words = torch.zeros_like(words)
            bilinear = (self.cells(cells) * words.unsqueeze(1)).sum(-1) * self.scale
            return bilinear + self.vision(cells).squeeze(-1)

    return Matcher()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--train-episodes", type=int, default=600)
    parser.add_argument("--val-episodes", type=int, default=150)
    parser.add_argument("--epochs", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()

    import torch
    import torch.nn.functional as F
    from torch.nn.utils.rnn import pad_sequence
    from train import build_benchmark, compose

    from vln.plugins.encoders.vocab import PAD_ID, Vocabulary

    torch.set_num_threads(1)
    benchmark = build_benchmark(compose(args.overrides))
    train = collect(benchmark, benchmark.train_split, args.train_episodes)
    val = collect(benchmark, "val_unseen", args.val_episodes)

    vocabulary = Vocabulary.build(train["own"])  # the lstm encoder's: PAD 0, UNK 1

    def tokens(texts: list[str]) -> torch.Tensor:
        ids = vocabulary.encode(texts, max_length=512)
        return pad_sequence([torch.tensor(row) for row in ids], batch_first=True, padding_value=PAD_ID)

    train_rgb, train_y = torch.from_numpy(train["rgb"]), torch.from_numpy(train["shares"])
    train_ep, train_tok = torch.from_numpy(train["episode"]), tokens(train["own"])
    val_rgb, val_y = torch.from_numpy(val["rgb"]), torch.from_numpy(val["shares"])
    val_ep = torch.from_numpy(val["episode"])
    val_own, val_other = tokens(val["own"]), tokens(val["other"])
    mostly = val_y > MOSTLY
    print(f"# {platform.machine()}, Python {platform.python_version()}, one thread; {len(train_y)} training "
          f"frames ({len(train['own'])} episodes), {len(val_y)} val_unseen frames; overrides "
          f"{args.overrides or 'none'}; cells mostly the goal room: {float(mostly.float().mean()):.2f}")
    print("| words | epoch | cell AUC | frame AUC | map change, another goal's words | s |")
    print("|---|---:|---:|---:|---:|---:|")
    for blank in (False, True):
        torch.manual_seed(args.seed)
        model = build_matcher(len(vocabulary), blank)
        optimizer = torch.optim.Adam(model.parameters(), 1e-3)
        rng = np.random.default_rng(args.seed)
        start = time.perf_counter()
        for epoch in range(1, args.epochs + 1):
            model.train()
            for batch in np.array_split(rng.permutation(len(train_y)), max(1, len(train_y) // 64)):
                index = torch.from_numpy(batch)
                loss = F.binary_cross_entropy_with_logits(
                    model(train_rgb[index], train_tok[train_ep[index]]), train_y[index])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            model.eval()
            with torch.no_grad():
                own, other = (torch.cat([model(val_rgb[i:i + 512], words[val_ep[i:i + 512]])
                                         for i in range(0, len(val_y), 512)])
                              for words in (val_own, val_other))
            change = float((own.sigmoid() - other.sigmoid()).abs().mean())
            cells, frames = auc(own.flatten(), mostly.flatten()), auc(own.max(1).values, mostly.any(1))
            label = "blanked" if blank else "own"
            print(f"| {label} | {epoch} | {cells:.3f} | {frames:.3f} | {change:.3f} | "
                  f"{time.perf_counter() - start:.0f} |", flush=True)


if __name__ == "__main__":
    main()
