"""A thesis sweep is one wandb group, each job a run named by its overrides with its choices in the
config, so the table can be rebuilt in the wandb UI. Checked on the files an offline run writes."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import pytest
from thesis_helpers import FAILING_SWEEP, sweep_with_failures, thesis_world

_BLOCK = 32768  # the record log wandb writes is LevelDB's log format: 32 KiB blocks, 7-byte headers
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4


def wandb_records(path: Path) -> list[bytes]:
    """The serialized protobuf records of a ``run-*.wandb`` file (wandb 0.31 has no Python
    reader any more; its Go core writes the same format ``wandb sync`` reads)."""
    data = path.read_bytes()
    ident, magic, _version = struct.unpack("<4sHB", data[:7])
    assert (ident, magic) == (b":W&B", 0xBEE1), f"{path}: not a wandb record log"
    records, pending, pos = [], b"", 7
    while pos + 7 <= len(data):
        left = _BLOCK - pos % _BLOCK
        if left < 7:  # a block's tail too short for a header is padding
            pos += left
            continue
        _crc, length, kind = struct.unpack("<IHB", data[pos:pos + 7])
        if kind == 0:
            pos += left
            continue
        chunk = data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind == _FULL:
            records.append(chunk)
        elif kind == _FIRST:
            pending = chunk
        elif kind == _MIDDLE:
            pending += chunk
        elif kind == _LAST:
            records.append(pending + chunk)
    return records


def wandb_run(run_dir: Path) -> tuple[str, str, dict]:
    """(group, display name, config) of the one offline wandb run under ``run_dir``."""
    from wandb.proto import wandb_internal_pb2 as pb

    [log] = list(run_dir.glob("wandb/offline-run-*/run-*.wandb"))
    for raw in wandb_records(log):
        record = pb.Record()
        record.ParseFromString(raw)
        if record.WhichOneof("record_type") == "run":
            config = {item.key: json.loads(item.value_json) for item in record.run.config.update}
            return record.run.run_group, record.run.display_name, config
    raise AssertionError(f"{log}: no run record")


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return thesis_world(tmp_path_factory.getbasetemp() / "thesis-world")


def test_a_sweep_is_one_wandb_group_with_the_choices_of_each_run(world: dict[str, Path]) -> None:
    """Failed jobs too: their runs carry the same group and choices, so the wandb table has the row."""
    sweep, _ = sweep_with_failures(world)
    runs = {}
    for job in sorted(p.parent for p in sweep.glob("*/results.json")):
        group, name, config = wandb_run(job)
        runs[config["choices"]["experiment"]] = (group, name, config)
    assert sorted(runs) == sorted(FAILING_SWEEP)
    for experiment, (group, name, config) in runs.items():
        assert group == str(sweep)
        assert f"experiment={experiment}" in name.split(",")  # Hydra's override dirname
        expected = {"thesis/roberta": ("roberta", "cma"), "thesis/stop": ("lstm", "stop")}.get(
            experiment, ("bert", "cma"))
        assert (config["choices"]["encoder"], config["choices"]["policy"]) == expected
        assert config["choices"]["env"] == "rooms" and config["profile"]["name"] == "embedded"
        assert config["train"] is (experiment in ("thesis/baseline", "thesis/roberta"))
