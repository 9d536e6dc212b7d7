"""Episodes of the Bisk et al. (2016) blocks corpus: one per instruction of every ``A0`` note.

An ``A0`` note describes a single move (state ``start`` -> state ``start + 1``) with several
instructions written by different workers; Misra et al. (2017) treat each instruction as its own
episode, which is what gives 11,871 / 1,719 / 3,177 episodes. Positions are kept as the x-z plane
only (blocks never leave the table, y is constant) so the world code works on (N, 2) arrays.
"""

from __future__ import annotations

import gzip
import json
import os
import string
import unicodedata
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vln.errors import UserError

SPLIT_FILES = {"train": "trainset.json.gz", "dev": "devset.json.gz", "test": "testset.json.gz"}
DECORATIONS = ("digit", "logo")
MAX_BLOCKS = 20
# what an instruction may hold once cleaned: printable ASCII, single spaces (the gymnasium Text space)
CHARSET = "".join(c for c in string.printable if c not in "\t\n\r\x0b\x0c")
MAX_INSTRUCTION_CHARS = 1000


def clean_instruction(text: str) -> str:
    """ASCII-fold and collapse whitespace, so every instruction fits one fixed Text space (a few
    corpus lines hold typographic quotes, newlines or zero-width characters)."""
    folded = unicodedata.normalize("NFKD", text.replace("\u2019", "'")).encode("ascii", "ignore").decode()
    return " ".join("".join(c if c in CHARSET else " " for c in folded).split())[:MAX_INSTRUCTION_CHARS]


@dataclass(frozen=True)
class BlocksEpisode:
    """One instruction with its start and goal configuration (x, z per block, metres)."""

    episode_id: str
    instruction_id: str
    instruction: str
    start: np.ndarray  # (N, 2) float64
    goal: np.ndarray  # (N, 2) float64
    block: int  # index of the one block that differs between start and goal
    decoration: str
    side_length: float
    height: float  # the y of every block, kept for paths reported as [x, y, z]

    @property
    def num_blocks(self) -> int:
        return int(self.start.shape[0])


def _xz(state: object, where: str) -> np.ndarray:
    arr = np.asarray(state, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or not 1 <= arr.shape[0] <= MAX_BLOCKS:
        raise UserError(f"{where}: a state must be a list of 1..{MAX_BLOCKS} [x, y, z] positions, "
                        f"got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise UserError(f"{where}: a state holds a non-finite coordinate")
    return arr


def load_split(data_dir: Path, split: str, decoration: str = "both") -> list[BlocksEpisode]:
    """Read ``{split}set.json.gz``; every malformed record is a UserError naming file and line."""
    if split not in SPLIT_FILES:
        raise UserError(f"unknown blocks split '{split}'; available: {', '.join(SPLIT_FILES)}")
    if decoration not in (*DECORATIONS, "both"):
        raise UserError(f"blocks decoration must be digit, logo or both, got '{decoration}'")
    path = Path(data_dir) / SPLIT_FILES[split]
    if not path.is_file():
        raise UserError(f"blocks data file not found: {path} (set env.data_dir or VLN_BLOCKS_DATA to the "
                        f"folder holding {', '.join(SPLIT_FILES.values())})")
    episodes: list[BlocksEpisode] = []
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read ({exc})") from None
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        try:
            record = json.loads(line)
            states, notes = record["states"], record["notes"]
            name, deco = str(record["filename"]), str(record["decoration"])
            side = float(record["side_length"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{where}: not a blocks record ({type(exc).__name__}: {exc})") from None
        if deco not in DECORATIONS:
            raise UserError(f"{where}: decoration must be digit or logo, got '{deco}'")
        if side <= 0:
            raise UserError(f"{where}: side_length must be positive, got {side}")
        if decoration != "both" and deco != decoration:
            continue
        for note in notes:
            if not isinstance(note, dict) or note.get("type") != "A0":
                continue
            try:
                s, g = int(note["start"]), int(note["finish"])
                texts = list(note["notes"])
                start_state, goal_state = states[s], states[g]
            except (KeyError, TypeError, ValueError, IndexError) as exc:
                raise UserError(f"{where}: A0 note {note.get('start')}->{note.get('finish')} is malformed "
                                f"({type(exc).__name__}: {exc})") from None
            start = _xz(start_state, f"{where} state {s}")
            goal = _xz(goal_state, f"{where} state {g}")
            if start.shape != goal.shape:
                raise UserError(f"{where}: states {s} and {g} have different numbers of blocks")
            moved = np.flatnonzero(np.linalg.norm(start[:, [0, 2]] - goal[:, [0, 2]], axis=1) > 1e-3)
            if moved.size != 1:
                raise UserError(f"{where}: A0 note {s}->{g} must move exactly one block, moves {moved.size}")
            for k, text in enumerate(texts):
                cleaned = clean_instruction(text) if isinstance(text, str) else ""
                if not cleaned:
                    raise UserError(f"{where}: A0 note {s}->{g} instruction {k} is not a non-empty string")
                eid = f"{name}:{s}:{k}"
                episodes.append(BlocksEpisode(
                    episode_id=eid, instruction_id=eid, instruction=cleaned,
                    start=start[:, [0, 2]].copy(), goal=goal[:, [0, 2]].copy(), block=int(moved[0]),
                    decoration=deco, side_length=side, height=float(start[0, 1])))
    if not episodes:
        raise UserError(f"{path}: no A0 episodes (decoration filter '{decoration}')")
    return episodes


def resolve_data_dir(configured: str, factory_data_dir: Path | None) -> Path:
    """Where the corpus is: the config, then VLN_BLOCKS_DATA, then beside the project.

    The project-root fallback (``../shared/data/blocks-bisk2016``) matches how CI lays the shared
    data out beside the checkout, so a plain ``vln run experiment=misra/stop`` finds it.
    """
    if configured:
        return Path(configured).expanduser()
    if os.environ.get("VLN_BLOCKS_DATA"):
        return Path(os.environ["VLN_BLOCKS_DATA"]).expanduser()
    candidates: list[Path] = []
    if factory_data_dir is not None:
        candidates.append(Path(factory_data_dir).expanduser() / "blocks-bisk2016")
    project_root = Path(__file__).resolve().parents[3]
    candidates += [project_root / ".." / "shared" / "data" / "blocks-bisk2016",
                   Path.cwd() / ".." / "shared" / "data" / "blocks-bisk2016"]
    for candidate in candidates:
        if (candidate / SPLIT_FILES["train"]).is_file() or (candidate / SPLIT_FILES["dev"]).is_file():
            return candidate.resolve()
    return candidates[-2].resolve()
