"""Reading the corpus (one-line UserErrors for bad files) and the rasteriser."""

from __future__ import annotations

import gzip
import json

import numpy as np
import pytest
from blocks_helpers import DATA

from vln.errors import UserError
from vln.plugins.envs.blocks.data import clean_instruction, load_split, resolve_data_dir
from vln.plugins.envs.blocks.render import Renderer


def _record(**overrides):
    record = {
        "filename": "toy", "decoration": "digit", "side_length": 0.1524,
        "states": [[[0.0, 0.1, 0.0], [0.5, 0.1, 0.5]], [[0.3, 0.1, 0.0], [0.5, 0.1, 0.5]]],
        "notes": [{"type": "A0", "start": 0, "finish": 1, "notes": ["move 1 up", "slide 1 north"]},
                  {"type": "A1", "start": 0, "finish": 1, "notes": ["ignored"]}],
    }
    record.update(overrides)
    return record


def _write(tmp_path, *records, raw: str | None = None):
    with gzip.open(tmp_path / "devset.json.gz", "wt") as f:
        f.write(raw if raw is not None else "\n".join(json.dumps(r) for r in records))
    return tmp_path


def test_one_episode_per_a0_instruction(tmp_path):
    eps = load_split(_write(tmp_path, _record()), "dev")
    assert [e.episode_id for e in eps] == ["toy:0:0", "toy:0:1"]
    assert eps[0].block == 0 and eps[0].num_blocks == 2
    np.testing.assert_allclose(eps[0].goal[0], [0.3, 0.0])
    assert load_split(tmp_path, "dev", "digit") and eps[1].instruction == "slide 1 north"
    with pytest.raises(UserError, match="no A0 episodes"):
        load_split(tmp_path, "dev", "logo")


@pytest.mark.parametrize("records, raw, message", [
    ((), "{not json", r"devset.json.gz:1: not a blocks record"),
    ((_record(states=[[[0.0, 0.1]], [[0.3, 0.1]]]),), None, r"devset.json.gz:1 state 0: a state must be"),
    ((_record(states=[[[0.0, 0.1, 0.0], [0.5, 0.1, 0.5]], [[0.3, 0.1, 0.0], [0.6, 0.1, 0.5]]]),), None,
     "must move exactly one block, moves 2"),
    ((_record(notes=[{"type": "A0", "start": 0, "finish": 5, "notes": ["x"]}]),), None,
     "A0 note 0->5 is malformed"),
    ((_record(decoration="emoji"),), None, "decoration must be digit or logo"),
    ((_record(notes=[{"type": "A0", "start": 0, "finish": 1, "notes": ["  "]}]),), None,
     "instruction 0 is not a non-empty string"),
])
def test_malformed_files_are_user_errors(tmp_path, records, raw, message):
    _write(tmp_path, *records, raw=raw)
    with pytest.raises(UserError, match=message):
        load_split(tmp_path, "dev")


def test_missing_files_and_splits(tmp_path):
    with pytest.raises(UserError, match="blocks data file not found: .*devset.json.gz"):
        load_split(tmp_path, "dev")
    with pytest.raises(UserError, match="unknown blocks split 'val'"):
        load_split(tmp_path, "val")


def test_data_dir_resolution(tmp_path, monkeypatch):
    monkeypatch.delenv("VLN_BLOCKS_DATA", raising=False)
    assert resolve_data_dir("/some/where", None).as_posix() == "/some/where"
    monkeypatch.setenv("VLN_BLOCKS_DATA", str(tmp_path))
    assert resolve_data_dir("", None) == tmp_path
    monkeypatch.delenv("VLN_BLOCKS_DATA")
    (tmp_path / "blocks-bisk2016").mkdir()
    _write(tmp_path / "blocks-bisk2016", _record())
    assert resolve_data_dir("", tmp_path) == (tmp_path / "blocks-bisk2016").resolve()
    if (DATA / "devset.json.gz").is_file():
        assert resolve_data_dir("", tmp_path / "elsewhere") == DATA.resolve()


def test_instructions_are_cleaned_to_the_text_space():
    assert clean_instruction("Move\u2019s  block\n 6\u200b left") == "Move's block 6 left"


def test_renderer_draws_distinct_blocks_where_they_are():
    r = Renderer(120, 1.25, 0.1524)
    blank = r.render(np.zeros((0, 2)), "digit")
    assert (blank == blank[0, 0]).all()
    one = r.render(np.array([[0.0, 0.0]]), "digit")
    changed = np.argwhere((one != blank).any(-1))
    assert np.allclose(changed.mean(0), [59.5, 59.5], atol=1.0)  # the table's centre
    north = r.render(np.array([[0.5, 0.0]]), "digit")
    assert np.argwhere((north != blank).any(-1))[:, 0].mean() < changed[:, 0].mean()  # north is up
    east = r.render(np.array([[0.0, -0.5]]), "digit")
    assert np.argwhere((east != blank).any(-1))[:, 1].mean() > changed[:, 1].mean()  # east (-z) is right
    for deco in ("digit", "logo"):
        sprites = {r.sprites[deco][i].tobytes() for i in range(20)}
        assert len(sprites) == 20, f"every {deco} block looks different"
