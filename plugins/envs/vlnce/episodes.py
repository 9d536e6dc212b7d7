"""VLN-CE episode files: R2R_VLNCE_v1-3 and RxR_VLNCE_v0 readers, an R2R_VLNCE writer, RxR text
features.

Layouts read (``root`` is the dataset folder, e.g. ``data/datasets/R2R_VLNCE_v1-3_preprocessed``):
  R2R  ``root/{split}/{split}.json.gz`` + ``root/{split}/{split}_gt.json.gz``
  RxR  ``root/{split}/{split}_{role}.json.gz`` + ``root/{split}/{split}_{role}_gt.json.gz``
       (role ``guide`` or ``follower``), text features
       ``root/text_features/rxr_{split}/{instruction_id:06}_{lang}_text_features.npz``.
The same files directly in ``root`` (``root/{split}.json.gz``) are accepted too. ``_gt`` files are
optional (VLN-CE ships none for ``test``): without one, the reference path stands in for the
dense ``gt_locations`` and ``gt_actions`` is empty.

Every problem is a ``UserError`` naming the file and, where there is one, the episode. With
``skip_invalid`` a bad episode is dropped instead and listed in ``EpisodeSet.skipped``, which the
benchmark reports: never silently.
"""

from __future__ import annotations

import gzip
import json
import zlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vln.errors import UserError
from vln.io import atomic_write_bytes

ROLES = ("guide", "follower")


@dataclass
class VLNEpisode:
    """One instruction-following episode (satisfies ``vln.interfaces.Episode``)."""

    episode_id: str
    instruction_id: str
    instruction: str
    scene_id: str  # as written in the file, relative to the scenes root
    start_position: list[float]
    start_rotation: list[float]  # quaternion [x, y, z, w]
    goal_position: list[float]
    goal_radius: float = 3.0
    reference_path: list[list[float]] = field(default_factory=list)
    gt_locations: list[list[float]] = field(default_factory=list)
    gt_actions: list[int] = field(default_factory=list)
    geodesic_distance: float = float("nan")
    language: str = "en-US"
    trajectory_id: str = ""
    instruction_tokens: list[int] | None = None
    role: str = ""
    split: str = ""
    scene_path: str = ""  # resolved file
    source: str = ""  # episode file it came from, for messages

    def where(self) -> str:
        return f"episode {self.episode_id} of {self.source}" if self.source else f"episode {self.episode_id}"


@dataclass
class EpisodeSet:
    episodes: list[VLNEpisode]
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (episode id, reason)
    instruction_vocab: dict[str, Any] | None = None


def read_json_gz(path: Path) -> Any:
    try:
        with gzip.open(path, "rt", encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise UserError(f"episode file not found: {path}") from None
    except (OSError, EOFError, zlib.error, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{path}: malformed or truncated .json.gz ({type(exc).__name__}: {exc})") from None


def _split_file(root: Path, split: str, suffix: str) -> Path:
    for candidate in (root / split / f"{split}{suffix}.json.gz", root / f"{split}{suffix}.json.gz"):
        if candidate.is_file():
            return candidate
    return root / split / f"{split}{suffix}.json.gz"


def available_splits(root: str | Path, dataset: str = "r2r") -> list[str]:
    """Splits present under ``root``, for error messages and listings."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = set()
    suffixes = [""] if dataset == "r2r" else [f"_{r}" for r in ROLES]
    for p in root.glob("**/*.json.gz"):
        name = p.name[: -len(".json.gz")]
        if name.endswith("_gt"):
            continue
        for suffix in suffixes:
            if suffix == "" or name.endswith(suffix):
                found.add(name[: len(name) - len(suffix)] if suffix else name)
    return sorted(found)


def _unknown_split(root: Path, split: str, dataset: str) -> UserError:
    known = ", ".join(available_splits(root, dataset)) or "none"
    return UserError(f"unknown split '{split}' in {root} ({dataset}); available: {known}")


def read_r2r(root: str | Path, split: str, scenes_dir: str | Path, *,
             skip_invalid: bool = False) -> EpisodeSet:
    root = Path(root)
    path = _split_file(root, split, "")
    if not path.is_file():
        raise _unknown_split(root, split, "r2r")
    return _read(path, _split_file(root, split, "_gt"), split, Path(scenes_dir), "", skip_invalid)


def read_rxr(root: str | Path, split: str, scenes_dir: str | Path, *, roles: Sequence[str] = ("guide",),
             languages: Sequence[str] | None = None, skip_invalid: bool = False) -> EpisodeSet:
    """RxR-Habitat episodes of the given roles, keeping ``languages`` (e.g. ["en-US", "en-IN"];
    None or ["*"] keeps all)."""
    root = Path(root)
    out = EpisodeSet([])
    keep = None if not languages or "*" in languages else set(languages)
    for role in roles:
        if role not in ROLES:
            raise UserError(f"unknown RxR role '{role}'; expected one of {', '.join(ROLES)}")
        path = _split_file(root, split, f"_{role}")
        if not path.is_file():
            raise _unknown_split(root, split, "rxr")
        gt_path = _split_file(root, split, f"_{role}_gt")
        part = _read(path, gt_path, split, Path(scenes_dir), role, skip_invalid)
        out.episodes += [e for e in part.episodes if keep is None or e.language in keep]
        out.skipped += part.skipped
    return out


def _read(path: Path, gt_path: Path, split: str, scenes_dir: Path, role: str,
          skip_invalid: bool) -> EpisodeSet:
    data = read_json_gz(path)
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise UserError(f"{path}: expected a JSON object with an 'episodes' list")
    gt: dict[str, Any] | None = None
    if gt_path.is_file():
        gt = read_json_gz(gt_path)
        if not isinstance(gt, dict):
            raise UserError(f"{gt_path}: expected a JSON object keyed by episode id")
    out = EpisodeSet([], instruction_vocab=data.get("instruction_vocab"))
    for i, raw in enumerate(data["episodes"]):
        eid = str(raw.get("episode_id", f"#{i}")) if isinstance(raw, dict) else f"#{i}"
        try:
            ep = _parse(raw, gt, gt_path, split, scenes_dir, role, path)
        except UserError as exc:
            if not skip_invalid:
                raise
            out.skipped.append((eid, str(exc)))
            continue
        out.episodes.append(ep)
    return out


def _vec(value: Any, n: int, what: str) -> list[float]:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not np.isfinite(arr).all():
        raise ValueError(f"{what} must be {n} finite numbers, got {value!r}")
    return arr.tolist()


def _points(value: Any, what: str) -> list[list[float]]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3 or len(arr) == 0 or not np.isfinite(arr).all():
        raise ValueError(f"{what} must be a non-empty list of [x, y, z]")
    return arr.tolist()


def _parse(raw: Any, gt: dict[str, Any] | None, gt_path: Path, split: str, scenes_dir: Path, role: str,
           path: Path) -> VLNEpisode:
    eid = str(raw.get("episode_id")) if isinstance(raw, dict) else "?"
    try:
        if not isinstance(raw, dict):
            raise ValueError("not a JSON object")
        instr = raw["instruction"]
        goal = raw["goals"][0]
        scene_id = str(raw["scene_id"])
        ep = VLNEpisode(
            episode_id=str(raw["episode_id"]),
            instruction_id=str(instr.get("instruction_id", raw["episode_id"])),
            instruction=str(instr["instruction_text"]),
            scene_id=scene_id,
            start_position=_vec(raw["start_position"], 3, "start_position"),
            start_rotation=_vec(raw["start_rotation"], 4, "start_rotation"),
            goal_position=_vec(goal["position"], 3, "goal position"),
            goal_radius=float(goal.get("radius", 3.0) or 3.0),
            reference_path=_points(raw.get("reference_path") or [goal["position"]], "reference_path"),
            geodesic_distance=float((raw.get("info") or {}).get("geodesic_distance", float("nan"))),
            language=str(instr.get("language", "en-US")),
            trajectory_id=str(raw.get("trajectory_id", "")),
            instruction_tokens=instr.get("instruction_tokens"),
            role=role,
            split=split,
            source=str(path),
        )
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        raise UserError(f"{path}: episode {eid} is malformed ({type(exc).__name__}: {exc})") from None
    if gt is not None:
        entry = gt.get(ep.episode_id)
        if not isinstance(entry, dict):
            raise UserError(f"{gt_path}: no ground truth for episode {ep.episode_id} of {path}")
        try:
            ep.gt_locations = _points(entry["locations"], "locations")
            ep.gt_actions = [int(a) for a in entry.get("actions", [])]
        except (KeyError, TypeError, ValueError) as exc:
            raise UserError(f"{gt_path}: ground truth of episode {ep.episode_id} is malformed "
                            f"({exc})") from None
    else:
        ep.gt_locations = [list(p) for p in ep.reference_path]
    scene = Path(scene_id)
    scene = scene if scene.is_absolute() else scenes_dir / scene
    if not scene.is_file():
        raise UserError(f"scene file not found: {scene} (episode {ep.episode_id} of {path})")
    ep.scene_path = str(scene)
    return ep


def _episode_int(eid: str) -> int | str:
    return int(eid) if eid.isdigit() else eid


def write_r2r(path_dir: str | Path, split: str, episodes: Iterable[VLNEpisode],
              instruction_vocab: dict[str, Any] | None = None) -> Path:
    """Write ``path_dir/{split}/{split}.json.gz`` and ``{split}_gt.json.gz`` in the R2R_VLNCE
    schema (numeric episode ids stay numbers, as in VLN-CE's files); returns the episodes file."""
    out_dir = Path(path_dir) / split
    records, gt = [], {}
    for ep in episodes:
        instruction: dict[str, Any] = {"instruction_text": ep.instruction}
        if ep.instruction_tokens is not None:
            instruction["instruction_tokens"] = list(ep.instruction_tokens)
        if ep.instruction_id != ep.episode_id:
            instruction["instruction_id"] = _episode_int(ep.instruction_id)
        if ep.language != "en-US":
            instruction["language"] = ep.language
        records.append({
            "episode_id": _episode_int(ep.episode_id),
            "trajectory_id": _episode_int(ep.trajectory_id or ep.episode_id),
            "scene_id": ep.scene_id,
            "start_position": list(ep.start_position),
            "start_rotation": list(ep.start_rotation),
            "info": {"geodesic_distance": float(ep.geodesic_distance)},
            "goals": [{"position": list(ep.goal_position), "radius": float(ep.goal_radius)}],
            "instruction": instruction,
            "reference_path": [list(p) for p in ep.reference_path],
        })
        gt[ep.episode_id] = {"locations": [list(p) for p in ep.gt_locations],
                             "forward_steps": int(sum(1 for a in ep.gt_actions if a == 1)),
                             "actions": list(ep.gt_actions)}
    payload: dict[str, Any] = {"episodes": records}
    if instruction_vocab is not None:
        payload["instruction_vocab"] = instruction_vocab
    path = out_dir / f"{split}.json.gz"
    atomic_write_bytes(path, gzip.compress(json.dumps(payload).encode(), mtime=0))
    atomic_write_bytes(out_dir / f"{split}_gt.json.gz", gzip.compress(json.dumps(gt).encode(), mtime=0))
    return path


def text_features_path(root: str | Path, split: str, instruction_id: str | int, language: str) -> Path:
    lang = language.split("-")[0]
    name = f"{int(instruction_id):06}_{lang}_text_features.npz"
    return Path(root) / "text_features" / f"rxr_{split}" / name


def load_text_features(root: str | Path, split: str, instruction_id: str | int,
                       language: str) -> tuple[np.ndarray, np.ndarray]:
    """RxR's precomputed BERT features of one instruction: tokens (L,) and features (L, D)."""
    path = text_features_path(root, split, instruction_id, language)
    try:
        with np.load(path) as data:
            tokens, features = data["tokens"], data["features"]
    except FileNotFoundError:
        raise UserError(f"text features not found: {path} (instruction {instruction_id})") from None
    except (OSError, KeyError, ValueError, zlib.error) as exc:
        raise UserError(f"{path}: malformed text features ({exc})") from None
    if features.ndim != 2 or len(tokens) != len(features):
        raise UserError(f"{path}: tokens {tokens.shape} and features {features.shape} do not match")
    return tokens, features


def check_start(ep: VLNEpisode, grid: Any) -> None:
    """Raise if the episode's start is not on the navigable area of its scene's grid."""
    if not bool(grid.is_navigable(np.asarray(ep.start_position).reshape(1, 3))[0]):
        raise UserError(f"start position {ep.start_position} is off the navigable area of {ep.scene_path} "
                        f"({ep.where()})")
