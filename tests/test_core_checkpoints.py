import numpy as np
import pytest
import torch

from vln.checkpoints import CheckpointManager, load_checkpoint, load_weights, save_checkpoint
from vln.errors import UserError


def _state():
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.Adam(model.parameters())
    model(torch.ones(1, 3)).sum().backward()
    optimizer.step()
    rng = np.random.default_rng(0).bit_generator.state
    return model, optimizer, {"policy": model.state_dict(), "optimizer": optimizer.state_dict(),
                              "rng": {"torch": torch.get_rng_state(), "numpy": rng,
                                      "legacy": np.random.get_state()},
                              "trainer": {"epoch": 3, "order": (1, 2)}}


def test_round_trip_restores_modules_optimizers_and_rng(tmp_path):
    model, optimizer, state = _state()
    save_checkpoint(tmp_path / "ck", state)
    loaded = load_checkpoint(tmp_path / "ck")
    fresh = torch.nn.Linear(3, 2)
    fresh.load_state_dict(loaded["policy"])
    assert torch.equal(fresh.weight, model.weight)
    opt = torch.optim.Adam(fresh.parameters())
    opt.load_state_dict(loaded["optimizer"])  # integer param ids survive JSON
    assert opt.state_dict()["state"][0]["exp_avg"].equal(optimizer.state_dict()["state"][0]["exp_avg"])
    assert loaded["trainer"] == {"epoch": 3, "order": (1, 2)}
    np.random.set_state(loaded["rng"]["legacy"])
    assert torch.equal(loaded["rng"]["torch"], state["rng"]["torch"])


def test_truncated_checkpoint_is_a_one_line_error(tmp_path):
    _, _, state = _state()
    path = save_checkpoint(tmp_path / "ck", state)
    data = (path / "tensors.safetensors").read_bytes()
    (path / "tensors.safetensors").write_bytes(data[: len(data) // 2])
    with pytest.raises(UserError, match="truncated or corrupt") as err:
        load_checkpoint(path)
    assert "\n" not in str(err.value)


def test_missing_checkpoint(tmp_path):
    with pytest.raises(UserError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "nope")


def test_manager_keeps_last_and_latest_is_complete(tmp_path):
    manager = CheckpointManager(tmp_path, keep=2)
    for step in (1, 2, 3):
        manager.save(step, {"x": torch.tensor([step])})
    manager.save(9, {"x": torch.tensor([9])}, tag="best")
    (manager.dir / ".step_000000004.tmp").mkdir()  # an interrupted save
    assert [p.name for p in manager.steps()] == ["step_000000002", "step_000000003"]
    assert manager.load()["x"].item() == 3 and manager.load()["step"] == 3
    assert manager.load(manager.dir / "best")["x"].item() == 9


def test_loading_does_not_unpickle(tmp_path):
    class Evil:
        pass

    with pytest.raises(TypeError, match="cannot store Evil"):
        save_checkpoint(tmp_path / "ck", {"obj": Evil()})


def test_weights_that_do_not_fit_are_a_one_line_error():
    saved = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2)).state_dict()
    fits = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2))
    load_weights(fits, saved, "ckpt")
    assert torch.equal(fits[1].weight, saved["1.weight"])
    cases = {
        "2 tensors of another shape \\(first: 0.bias, saved \\(4,\\), built \\(5,\\)\\)":
            torch.nn.Sequential(torch.nn.Linear(3, 5), torch.nn.Linear(4, 2)),
        "0 tensors of another shape, 2 missing \\(first: 2.bias\\), 0 unexpected;":
            torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Linear(4, 2), torch.nn.Linear(2, 2)),
        "0 tensors of another shape, 0 missing, 2 unexpected \\(first: 1.bias\\);":
            torch.nn.Sequential(torch.nn.Linear(3, 4)),
    }
    for message, module in cases.items():
        with pytest.raises(UserError, match=f"checkpoint ckpt: .* do not fit the Sequential .*: {message}"):
            load_weights(module, saved, "ckpt")
