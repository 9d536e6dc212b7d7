"""Checkpoints as safetensors (tensors) + JSON (everything else): loading never unpickles code.

A checkpoint is a directory ``checkpoints/<tag>/`` holding ``tensors.safetensors`` and
``state.json``. It is written into a temporary directory and renamed into place, so a run killed
mid-save leaves the previous checkpoint intact and ``latest()`` only ever sees complete ones.
State is any nesting of dicts, lists, tuples, tensors, numpy arrays and JSON scalars — which covers
``module.state_dict()``, ``optimizer.state_dict()`` (integer keys included) and RNG states.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Any

from vln.errors import UserError

TENSORS = "tensors.safetensors"
STATE = "state.json"
_STEP_DIR = re.compile(r"^step_(\d+)$")


def _encode(value: Any, prefix: str, tensors: dict[str, Any]) -> Any:
    import numpy as np
    import torch

    if isinstance(value, torch.Tensor):
        tensors[prefix] = value.detach().cpu().contiguous().clone()
        return {"__tensor__": prefix}
    if isinstance(value, np.ndarray):
        return {"__ndarray__": value.tolist(), "dtype": str(value.dtype)}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        if all(isinstance(k, str) for k in value):
            return {k: _encode(v, f"{prefix}/{k}", tensors) for k, v in value.items()}
        return {"__items__": [[k, _encode(v, f"{prefix}/{k}", tensors)] for k, v in value.items()]}
    if isinstance(value, tuple):
        return {"__tuple__": [_encode(v, f"{prefix}/{i}", tensors) for i, v in enumerate(value)]}
    if isinstance(value, list):
        return [_encode(v, f"{prefix}/{i}", tensors) for i, v in enumerate(value)]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"checkpoint state at {prefix!r}: cannot store {type(value).__name__}")


def _decode(value: Any, tensors: dict[str, Any]) -> Any:
    import numpy as np

    if isinstance(value, dict):
        if "__tensor__" in value:
            return tensors[value["__tensor__"]]
        if "__ndarray__" in value:
            return np.asarray(value["__ndarray__"], dtype=value["dtype"])
        if "__items__" in value:
            return {k: _decode(v, tensors) for k, v in value["__items__"]}
        if "__tuple__" in value:
            return tuple(_decode(v, tensors) for v in value["__tuple__"])
        return {k: _decode(v, tensors) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, tensors) for v in value]
    return value


def save_checkpoint(path: str | os.PathLike[str], state: dict[str, Any]) -> Path:
    """Write ``state`` as checkpoint directory ``path``, replacing any previous one atomically."""
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}."))
    try:
        tensors: dict[str, Any] = {}
        encoded = _encode(state, "", tensors)
        save_file(tensors, str(tmp / TENSORS))
        (tmp / STATE).write_text(json.dumps(encoded), encoding="utf-8")
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def load_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a checkpoint directory; a missing, truncated or foreign file is a one-line UserError."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    if path.is_file() and path.name in {TENSORS, STATE}:
        path = path.parent
    if not (path / STATE).is_file() or not (path / TENSORS).is_file():
        raise UserError(f"checkpoint not found: {path} (expected {STATE} and {TENSORS} in it)")
    try:
        tensors = load_file(str(path / TENSORS))
        encoded = json.loads((path / STATE).read_text(encoding="utf-8"))
        return _decode(encoded, tensors)
    except (SafetensorError, json.JSONDecodeError, KeyError, OSError, ValueError) as exc:
        raise UserError(f"checkpoint {path} is truncated or corrupt: {exc}") from None


def _first(keys: Any) -> str:
    """A default that grew a component (a checkpoint from before it) shows by name."""
    return f" (first: {sorted(keys)[0]})" if keys else ""


def load_weights(module: Any, weights: dict[str, Any], source: str | os.PathLike[str]) -> None:
    """``module.load_state_dict(weights)``, with a one-line UserError when they do not fit.

    Weights meet another module when a run is evaluated or resumed with other sizes than it was
    trained with (``vln eval checkpoint=... policy.hidden_size=...``); torch would list every
    tensor in a multi-line RuntimeError.
    """

    def shape(value: Any) -> tuple[int, ...] | None:  # None: a module's extra state, any value
        return tuple(value.shape) if hasattr(value, "shape") else None

    own = module.state_dict()
    shapes = sorted(k for k in own.keys() & weights.keys() if shape(own[k]) != shape(weights[k]))
    result = None if shapes else module.load_state_dict(weights, strict=False)
    missing, unexpected = (result.missing_keys, result.unexpected_keys) if result else ((), ())
    if shapes or missing or unexpected:
        where = ""
        if shapes:
            where = f" (first: {shapes[0]}, saved {shape(weights[shapes[0]])}, built {shape(own[shapes[0]])})"
        raise UserError(
            f"checkpoint {source}: its weights do not fit the {type(module).__name__} this config builds: "
            f"{len(shapes)} tensors of another shape{where}, {len(missing)} missing{_first(missing)}, "
            f"{len(unexpected)} unexpected{_first(unexpected)}; "
            "use the sizes and components it was trained with"
        )


class CheckpointManager:
    """Numbered checkpoints of one run, plus named ones (``best``); keeps the last ``keep``."""

    def __init__(self, run_dir: str | os.PathLike[str], keep: int = 2) -> None:
        self.dir = Path(run_dir) / "checkpoints"
        self.keep = keep

    def save(self, step: int, state: dict[str, Any], tag: str | None = None) -> Path:
        path = save_checkpoint(self.dir / (tag or f"step_{step:09d}"), {"step": step, **state})
        if tag is None:
            for old in self.steps()[: -self.keep]:
                shutil.rmtree(old, ignore_errors=True)
        return path

    def steps(self) -> list[Path]:
        if not self.dir.is_dir():
            return []
        found = [p for p in self.dir.iterdir() if _STEP_DIR.match(p.name) and (p / STATE).is_file()]
        return sorted(found, key=lambda p: int(_STEP_DIR.match(p.name).group(1)))

    def latest(self) -> Path | None:
        steps = self.steps()
        return steps[-1] if steps else None

    def load(self, path: str | os.PathLike[str] | None = None) -> dict[str, Any]:
        path = path if path is not None else self.latest()
        if path is None:
            raise UserError(f"no checkpoint in {self.dir}")
        return load_checkpoint(path)
