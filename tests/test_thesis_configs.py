"""The thesis experiments and profiles compose to the rows of Table 6.1, on both profiles, without
changing the default run."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_module
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf
from thesis_helpers import EXPERIMENTS

from vln import cli, plugin_manager
from vln.plugins.encoders import find_packaged_minilm

FOUR = ["adp", "cpca", "gid", "pbl"]
# experiment -> (encoder, aux tasks, policy, trains?)
ROWS = {
    "baseline": ("bert", [], "cma", True),
    "starter": ("bert", [], "cma", False),
    "roberta": ("roberta", [], "cma", True),
    "roberta_ft": ("roberta", [], "cma", True),
    "aux": ("bert", FOUR, "cma", True),
    "aux_roberta": ("roberta", FOUR, "cma", True),
    "aux_no_adp": ("bert", ["cpca", "gid", "pbl"], "cma", True),
    "aux_progress": ("bert", ["cpca", "gid", "pbl", "progress"], "cma", True),
    "stop": ("lstm", [], "stop", False),
    "random": ("lstm", [], "random", False),
    "oracle": ("lstm", [], "oracle", False),
}


def _compose(overrides: list[str]) -> dict:
    plugin_manager.load()
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        return OmegaConf.to_container(compose("config", overrides=overrides), resolve=True)


def _additions(cfg: dict) -> tuple:
    policy = cfg["policy"]
    return policy["room_head"], policy["bump_sensor"], policy["progress_monitor"], policy["visual_dropout"]


def test_the_sweep_glob_is_exactly_the_table_rows():
    """`experiment=glob(thesis/*)` (Hydra's glob lists a folder's own options only; the CLI expands
    globs into subfolders) selects every row and nothing else."""
    plugin_manager.load()
    swept = cli._expand_nested_globs(["-m", "experiment=glob(thesis/*)", "seed=0,1,2"])
    assert swept[0] == "-m" and swept[2] == "seed=0,1,2"
    assert swept[1] == "experiment=" + ",".join(f"thesis/{n}" for n in sorted(ROWS))
    assert sorted(ROWS) == sorted(EXPERIMENTS)
    assert cli._expand_nested_globs(["experiment=glob(thesis/aux*,exclude=thesis/aux_roberta)"]) == \
        ["experiment=thesis/aux,thesis/aux_no_adp,thesis/aux_progress"]
    assert cli._expand_nested_globs(["encoder=glob(*)"]) == ["encoder=glob(*)"]  # Hydra's own
    with pytest.raises(SystemExit):
        cli._expand_nested_globs(["experiment=glob(thesis/nothing*)"])
    with initialize_config_module(config_module="vln.conf", version_base="1.3"):
        profiles = GlobalHydra.instance().config_loader().get_group_options("profile")
    assert sorted(profiles) == ["embedded", "rxr"]


@pytest.mark.parametrize("name", sorted(ROWS))
def test_embedded_rows(name, monkeypatch):
    monkeypatch.delenv("VLN_ROBERTA", raising=False)
    monkeypatch.delenv("VLN_STARTER_CHECKPOINT", raising=False)
    cfg = _compose([f"experiment=thesis/{name}"])
    encoder, aux, policy, trains = ROWS[name]
    assert cfg["profile"]["name"] == "embedded"
    assert (cfg["env"]["name"], cfg["encoder"]["name"], sorted(cfg.get("aux") or {}), cfg["policy"]["name"],
            cfg["train"]) == ("rooms", encoder, aux, policy, trains)
    assert (cfg["device"], cfg["num_threads"]) == ("cpu", 1)
    assert cfg["eval"]["splits"] == ["val_unseen"]
    if trains:  # the thesis's recipe: teacher forcing
        assert (cfg["trainer"]["name"], cfg["trainer"]["num_episodes"], cfg["trainer"]["batch_size"]) == \
            ("imitation", 300, 5)
    if encoder == "bert":  # the real pretrained BERT-architecture model the PyPI package ships
        assert cfg["encoder"]["model"] == str(find_packaged_minilm())
        assert '"model_type": "bert"' in (find_packaged_minilm() / "config.json").read_text()
    if encoder == "roberta":  # never a silent stand-in: the real name, found locally or failing
        assert cfg["encoder"]["model"] == "roberta-base"
        assert cfg["encoder"]["mlm"]["steps"] == (40 if name == "roberta_ft" else 0)
    if policy == "cma":
        assert cfg["policy"]["hidden_size"] == 256 and cfg["encoder"]["mode"] == "frozen"
        assert cfg["aux_fusion"] == "attention"
        # the thesis's CMA is VLN-CE's: none of the default run's additions (conf/thesis/cma.yaml)
        assert _additions(cfg) == (False, False, False, 0.0)
    if name == "starter":
        assert "VLN_STARTER_CHECKPOINT" in cfg["checkpoint"]  # the error a missing one reports
    if name == "random":
        assert cfg["policy"]["probs"] == [0.02, 0.68, 0.15, 0.15]


def test_random_draws_follow_the_run_seed():
    assert _compose(["experiment=thesis/random", "seed=7"])["policy"]["seed"] == 7


def test_environment_variables_choose_the_checkpoints(monkeypatch, tmp_path):
    monkeypatch.setenv("VLN_ROBERTA", str(tmp_path / "my-roberta"))
    monkeypatch.setenv("VLN_STARTER_CHECKPOINT", str(tmp_path / "ckpt"))
    assert _compose(["experiment=thesis/aux_roberta"])["encoder"]["model"] == str(tmp_path / "my-roberta")
    assert _compose(["experiment=thesis/starter"])["checkpoint"] == str(tmp_path / "ckpt")
    # the command line still wins over both
    assert _compose(["experiment=thesis/starter", "checkpoint=/x"])["checkpoint"] == "/x"


@pytest.mark.parametrize("name", sorted(ROWS))
def test_rxr_rows(name, monkeypatch, tmp_path):
    monkeypatch.setenv("VLN_RXR_ROOT", str(tmp_path))
    for var in ("VLN_ROBERTA", "VLN_BERT"):
        monkeypatch.delenv(var, raising=False)
    cfg = _compose([f"experiment=thesis/{name}", "profile=rxr"])
    encoder, aux, policy, trains = ROWS[name]
    assert (cfg["encoder"]["name"], sorted(cfg.get("aux") or {}), cfg["policy"]["name"], cfg["train"]) == \
        (encoder, aux, policy, trains)
    env = cfg["env"]
    assert (env["name"], env["dataset"], env["sensor_preset"], env["data_root"]) == \
        ("vlnce", "rxr", "rxr", str(tmp_path))
    assert Path(cfg["visual"]["checkpoint"]) == tmp_path / "ddppo-models" / "gibson-2plus-resnet50.pth"
    assert cfg["device"] == "cuda"
    if trains:  # appendix B: every training episode, batches of 1, 15 epochs, lr 2.5e-4
        trainer = cfg["trainer"]
        assert (trainer["name"], trainer["num_episodes"], trainer["batch_size"], trainer["epochs"],
                trainer["lr"], trainer["inflection_weight"]) == ("imitation", 0, 1, 15, 2.5e-4, 1.9)
    if encoder in ("bert", "roberta"):
        assert cfg["encoder"]["model"] == {"bert": "bert-base-multilingual-cased",
                                           "roberta": "roberta-large"}[encoder]
    if policy == "cma":
        assert cfg["policy"]["hidden_size"] == 512 and _additions(cfg) == (False, False, False, 0.0)
    if policy == "random":
        assert len(cfg["policy"]["probs"]) == 6  # RxR's action set has LOOK_UP / LOOK_DOWN


def test_the_default_profile_leaves_a_plain_run_as_it_is():
    """profile=embedded is the default, for the thesis experiments to read; a plain `vln run`
    composes exactly as with no profile at all, bar the inert `profile` node."""
    cfg = _compose([])
    assert cfg.pop("profile")["name"] == "embedded"
    assert cfg == _compose(["~profile"])
    assert cfg["trainer"]["name"] == "dagger" and cfg["encoder"]["name"] == "lstm"


def test_profile_knobs_override_in_a_sweep_too():
    """A multirun composes its non-sweep overrides before any experiment is chosen: the profile's
    knobs exist by then because the profile is in the primary defaults list."""
    cfg = _compose(["profile.mlm.steps=7", "experiment=thesis/roberta_ft"])
    assert cfg["encoder"]["mlm"]["steps"] == 7
    assert _compose(["profile.mlm.steps=7"])["profile"]["mlm"]["steps"] == 7
