"""Visual encoders: cnn, depth (DD-PPO GroupNorm ResNet + checkpoints) and resnet (torchvision)."""

from __future__ import annotations

import sys
import types
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torch import nn

from vln import plugin_manager
from vln.errors import UserError
from vln.plugins.encoders import CNNVisualConfig, DepthResNetVisualConfig, ResNetVisualConfig
from vln.plugins.encoders.visual import DepthResNet, build_cnn, build_depth, build_resnet


def _obs(batch: int = 2, size: int = 64, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "rgb": torch.randint(0, 256, (batch, size, size, 3), generator=g, dtype=torch.uint8),
        "depth": torch.rand(batch, size, size, 1, generator=g),
    }


def _cfg(schema: type, **overrides: object) -> object:
    return OmegaConf.merge(OmegaConf.structured(schema), overrides)


def test_cnn_shapes_and_leading_dimensions() -> None:
    encoder = build_cnn(_cfg(CNNVisualConfig))
    assert encoder.output_sizes == {"rgb": 256, "depth": 128} and encoder.num_cells == {
        "rgb": 16,
        "depth": 16,
    }
    out = encoder(_obs())
    assert out["rgb"][0].shape == (2, 16, 256) and out["rgb"][1].shape == (2, 256)
    assert out["depth"][0].shape == (2, 16, 128) and out["depth"][1].shape == (2, 128)
    obs = _obs(batch=6)
    sequence = encoder({k: v.view(3, 2, *v.shape[1:]) for k, v in obs.items()})  # (T, B, ...)
    flat = encoder(obs)
    assert sequence["rgb"][0].shape == (3, 2, 16, 256)
    torch.testing.assert_close(sequence["depth"][1].reshape(6, -1), flat["depth"][1])


def test_cnn_other_resolutions_pool_to_the_grid() -> None:
    encoder = build_cnn(_cfg(CNNVisualConfig, grid=2, rgb_size=8, depth_size=4))
    out = encoder(_obs(size=96))
    assert out["rgb"][0].shape == (2, 4, 8) and out["depth"][1].shape == (2, 4)
    with pytest.raises(UserError, match="at least 36x36"):
        encoder(_obs(size=32))


def test_cnn_is_deterministic_per_seed_and_trains() -> None:
    outs = []
    for seed in (0, 0, 1):
        torch.manual_seed(seed)
        outs.append(build_cnn(_cfg(CNNVisualConfig))(_obs())["rgb"][1])
    assert torch.equal(outs[0], outs[1]) and not torch.allclose(outs[0], outs[2])
    encoder = build_cnn(_cfg(CNNVisualConfig))
    out = encoder(_obs())
    sum(part.sum() for pair in out.values() for part in pair).backward()
    assert all(p.grad is not None for p in encoder.parameters())


def test_modalities_and_bad_observations() -> None:
    encoder = build_cnn(_cfg(CNNVisualConfig, modalities=["rgb"]))
    assert set(encoder({"rgb": _obs()["rgb"]})) == {"rgb"}
    with pytest.raises(UserError, match="needs observation 'rgb'"):
        encoder({"depth": _obs()["depth"]})
    with pytest.raises(UserError, match=r"'rgb' must be \(..., H, W, 3\)"):
        encoder({"rgb": torch.zeros(2, 64, 64, 4, dtype=torch.uint8)})
    with pytest.raises(UserError, match="visual.modalities"):
        build_cnn(_cfg(CNNVisualConfig, modalities=["semantic"]))


TINY_DEPTH = {
    "backbone": "resnet18",
    "baseplanes": 8,
    "compression_channels": 16,
    "depth_size": 12,
    "rgb_size": 10,
}


@pytest.mark.parametrize("arch", ["resnet18", "resnet50"])
def test_depth_resnet_shapes(arch: str) -> None:
    encoder = build_depth(_cfg(DepthResNetVisualConfig, **{**TINY_DEPTH, "backbone": arch}))
    branch = encoder.branches["depth"]
    assert branch.trainable and all(p.requires_grad for p in branch.backbone.parameters())
    assert any(isinstance(m, nn.GroupNorm) for m in branch.backbone.modules())
    assert not any(isinstance(m, nn.BatchNorm2d) for m in branch.backbone.modules())
    out = encoder(_obs())
    assert out["depth"][0].shape == (2, 16, 12) and out["depth"][1].shape == (2, 12)
    assert out["rgb"][0].shape == (2, 16, 10)
    assert branch.backbone(torch.rand(1, 1, 128, 128)).shape == (1, 16, 2, 2)  # 1/64 of the input side
    unpooled = DepthResNet(arch=arch, baseplanes=8, compression_channels=16, input_pool=False)
    assert unpooled(torch.rand(1, 1, 64, 64)).shape == (1, 16, 2, 2)


def test_vlnce_default_depth_resnet_size() -> None:
    net = DepthResNet(arch="resnet50", baseplanes=32, compression_channels=128, input_pool=True)
    assert net(torch.rand(1, 1, 256, 256)).shape == (1, 128, 4, 4)  # 2048 values, as DD-PPO
    assert 5_000_000 < sum(p.numel() for p in net.parameters()) < 10_000_000


def _ddppo_file(path: Path, net: DepthResNet) -> Path:
    state = {f"actor_critic.net.visual_encoder.{k}": v for k, v in net.state_dict().items()}
    state["actor_critic.net.state_encoder.rnn.weight_ih_l0"] = torch.zeros(3)
    state["actor_critic.action_distribution.linear.weight"] = torch.zeros(2)
    torch.save({"state_dict": state, "extra_state": {"step": 1}}, path)
    return path


def test_depth_checkpoint_formats_load_and_freeze(tmp_path: Path) -> None:
    from safetensors.torch import save_file

    torch.manual_seed(5)
    source = DepthResNet(arch="resnet18", baseplanes=8, compression_channels=16, input_pool=True)
    files = [_ddppo_file(tmp_path / "ddppo.pth", source), tmp_path / "plain.pt", tmp_path / "w.safetensors"]
    torch.save(source.state_dict(), files[1])
    save_file(source.state_dict(), str(files[2]))
    for path in files:
        torch.manual_seed(0)
        encoder = build_depth(_cfg(DepthResNetVisualConfig, **TINY_DEPTH, checkpoint=str(path)))
        branch = encoder.branches["depth"]
        for key, value in source.state_dict().items():
            assert torch.equal(branch.backbone.state_dict()[key], value), (path.name, key)
        assert not branch.trainable and not any(p.requires_grad for p in branch.backbone.parameters())
        assert all(p.requires_grad for p in branch.pool.parameters())  # the heads still train
        encoder.train()
        assert not branch.backbone.training and branch.pool.training
    mixed = encoder.eval()  # frozen depth backbone, trainable RGB CNN: the backbone-cache protocol
    assert mixed.frozen_backbone and not build_cnn(_cfg(CNNVisualConfig)).frozen_backbone
    obs = _obs(batch=4)
    stored = mixed.frozen_features({k: v.view(2, 2, *v.shape[1:]) for k, v in obs.items()})
    assert stored["depth"].shape == (2, 2, 16, 4, 4) and stored["rgb"].dtype == torch.uint8
    direct, via_cache = (
        mixed(obs),
        mixed.from_frozen_features({k: v.flatten(0, 1) for k, v in stored.items()}),
    )
    for name in ("rgb", "depth"):
        for a, b in zip(direct[name], via_cache[name], strict=True):
            torch.testing.assert_close(a, b)
    trainable = build_depth(
        _cfg(DepthResNetVisualConfig, **TINY_DEPTH, checkpoint=str(files[1]), trainable=True)
    )
    assert all(p.requires_grad for p in trainable.branches["depth"].backbone.parameters())


def test_depth_checkpoint_errors(tmp_path: Path) -> None:
    cfg = _cfg(DepthResNetVisualConfig, **TINY_DEPTH)
    with pytest.raises(UserError, match="file not found"):
        build_depth(OmegaConf.merge(cfg, {"checkpoint": str(tmp_path / "absent.pth")}))
    good = _ddppo_file(
        tmp_path / "ddppo.pth",
        DepthResNet(arch="resnet18", baseplanes=8, compression_channels=16, input_pool=True),
    )
    truncated = tmp_path / "truncated.pth"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(UserError, match="truncated.pth: cannot read it"):
        build_depth(OmegaConf.merge(cfg, {"checkpoint": str(truncated)}))
    with pytest.raises(UserError, match="does not match visual.backbone"):
        build_depth(OmegaConf.merge(cfg, {"checkpoint": str(good), "backbone": "resnet50"}))
    pickled = tmp_path / "pickled.pth"
    torch.save({"state_dict": {}, "config": types.SimpleNamespace(a=1)}, pickled)
    with pytest.raises(UserError, match="re-save just the tensors"):
        build_depth(OmegaConf.merge(cfg, {"checkpoint": str(pickled)}))
    with pytest.raises(UserError, match="visual.backbone='resnet34'"):
        build_depth(OmegaConf.merge(cfg, {"backbone": "resnet34"}))


def test_resnet_without_torchvision_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "torchvision", None)
    monkeypatch.setitem(sys.modules, "torchvision.models", None)
    with pytest.raises(UserError, match=r"pip install vln\[vision\]"):
        build_resnet(_cfg(ResNetVisualConfig))


class _StandInResNet(nn.Module):
    """torchvision's ResNet interface (children ending in avgpool, fc) for machines without it."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 8, 3, stride=4, padding=1)
        self.bn1 = nn.BatchNorm2d(8)
        self.layer = nn.Conv2d(8, 16, 3, stride=8, padding=1)
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(16, 10)


def _torchvision_models(monkeypatch: pytest.MonkeyPatch) -> tuple[str, type[nn.Module]]:
    try:
        import torchvision.models as models

        return "resnet18", models.resnet18
    except Exception:
        stand_in = types.ModuleType("torchvision.models")
        stand_in.resnet18 = lambda weights=None: _StandInResNet()
        package = types.ModuleType("torchvision")
        package.models = stand_in
        monkeypatch.setitem(sys.modules, "torchvision", package)
        monkeypatch.setitem(sys.modules, "torchvision.models", stand_in)
        return "resnet18", stand_in.resnet18


def test_resnet_rgb_frozen_with_local_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    arch, make = _torchvision_models(monkeypatch)
    torch.manual_seed(3)
    source = make(weights=None)
    torch.save(source.state_dict(), tmp_path / "resnet18-imagenet.pth")
    cfg = _cfg(ResNetVisualConfig, arch=arch, weights=str(tmp_path / "resnet18-imagenet.pth"), rgb_size=32)
    encoder = build_resnet(cfg)
    branch = encoder.branches["rgb"]
    assert not branch.trainable and not any(p.requires_grad for p in branch.backbone.parameters())
    assert torch.equal(branch.backbone[0].weight, source.conv1.weight)
    encoder.train()
    assert not branch.backbone.training  # BatchNorm statistics stay the pretrained ones
    out = encoder(_obs())
    assert out["rgb"][0].shape == (2, 16, 32) and out["rgb"][1].shape == (2, 32)
    assert out["depth"][0].shape == (2, 16, 128)
    torch.testing.assert_close(branch.mean.flatten(), torch.tensor([0.485, 0.456, 0.406]))
    scratch = build_resnet(_cfg(ResNetVisualConfig, arch=arch, modalities=["rgb"]))
    assert scratch.branches["rgb"].trainable  # no weights: trained from scratch rather than frozen random
    with pytest.raises(UserError, match="visual.weights=.*file not found"):
        build_resnet(OmegaConf.merge(cfg, {"weights": str(tmp_path / "absent.pth")}))
    (tmp_path / "other.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not resnet18 ImageNet weights"):
        build_resnet(OmegaConf.merge(cfg, {"weights": str(tmp_path / "other.pth")}))


def test_registered_visual_encoders_build() -> None:
    registry = plugin_manager.load()
    assert {"cnn", "resnet", "depth"} <= set(registry.names("visual_encoders"))
    component = registry.get("visual_encoders", "cnn")
    encoder = component.build(OmegaConf.structured(component.config), benchmark=None)
    assert set(encoder(_obs())) == {"rgb", "depth"}
