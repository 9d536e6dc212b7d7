"""Visual encoders: one backbone per modality, each giving spatial cells (B, N, D) and a pooled (B, D).

Every backbone's final map is average-pooled to a ``grid`` x ``grid`` map (a no-op where it
already has that size, as SimpleCNN on 64x64 and the depth ResNet on 256x256 do), so N = grid² is
known when the module is built: the policy's attention and the learned position embedding can be
sized before any image is seen, whatever the camera resolution. Spatial cells get a 1x1
projection to D plus a learned per-cell embedding (VLN-CE concatenates a 64-d one; adding keeps a
single D per modality); the pooled vector is a linear layer over the whole flattened grid, as
VLN-CE's ``visual_fc``.

Frozen backbones run under ``no_grad`` and stay in eval mode when the policy trains.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from vln.errors import UserError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
MODALITIES = {"rgb": 3, "depth": 1}


class Branch(nn.Module):
    def __init__(
        self,
        modality: str,
        backbone: nn.Module,
        channels: int,
        size: int,
        grid: int,
        *,
        trainable: bool = True,
        normalize: tuple[Sequence[float], Sequence[float]] | None = None,
    ) -> None:
        super().__init__()
        self.modality, self.size, self.grid, self.trainable = modality, size, grid, trainable
        self.backbone = backbone
        for p in backbone.parameters():
            p.requires_grad_(trainable)
        mean, std = normalize if normalize is not None else ((0.0,), (1.0,))
        self.register_buffer("mean", torch.tensor(mean).view(1, -1, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, -1, 1, 1), persistent=False)
        self.cell = nn.Sequential(nn.Conv2d(channels, size, kernel_size=1), nn.ReLU(True))
        self.position = nn.Parameter(torch.randn(grid * grid, size) * 0.1)
        self.pool = nn.Sequential(nn.Flatten(), nn.Linear(channels * grid * grid, size), nn.ReLU(True))

    def train(self, mode: bool = True) -> Branch:
        super().train(mode)
        if not self.trainable:
            self.backbone.eval()  # BatchNorm statistics of pretrained weights must not drift
        return self

    def feature_map(self, images: torch.Tensor) -> torch.Tensor:
        """images (B, H, W, C) as the environment gives them (uint8 RGB, float depth) -> the
        backbone's map pooled to the grid, (B, C, grid, grid)."""
        x = images.to(self.mean.device).permute(0, 3, 1, 2).float()
        if self.modality == "rgb":
            x = x / 255.0
        x = (x - self.mean) / self.std
        with torch.set_grad_enabled(self.trainable and torch.is_grad_enabled()):
            fmap = self.backbone(x)
        if fmap.shape[-2:] != (self.grid, self.grid):
            fmap = F.adaptive_avg_pool2d(fmap, self.grid)
        return fmap

    def heads(self, fmap: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        spatial = self.cell(fmap).flatten(2).transpose(1, 2) + self.position
        return spatial, self.pool(fmap)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.heads(self.feature_map(images))


def _flat(fn: Callable[[torch.Tensor], Any], x: torch.Tensor, trailing: int) -> Any:
    """``fn`` over (N, *trailing dims) with any leading dims folded into N and restored after."""
    lead = x.shape[: x.dim() - trailing]
    out = fn(x.reshape(-1, *x.shape[x.dim() - trailing :]))

    def unfold(t: torch.Tensor) -> torch.Tensor:
        return t.reshape(*lead, *t.shape[1:])

    return tuple(unfold(t) for t in out) if isinstance(out, tuple) else unfold(out)


class VisualEncoder(nn.Module):
    """obs {modality: (..., H, W, C)} -> {modality: (spatial (..., N, D), pooled (..., D))}.

    Leading dimensions are free, so a policy can pass (T, B, H, W, C) sequences unflattened.

    Where a backbone is frozen under trainable heads, ``frozen_backbone`` is True and
    ``frozen_features`` / ``from_frozen_features`` split the computation, so a trainer can store
    the frozen part once (VLN-CE's feature LMDB) and keep training the heads. Trainable branches
    pass their images through unchanged.
    """

    def __init__(self, branches: dict[str, Branch]) -> None:
        super().__init__()
        self.branches = nn.ModuleDict(branches)
        self.output_sizes = {name: branch.size for name, branch in branches.items()}
        self.num_cells = {name: branch.grid * branch.grid for name, branch in branches.items()}

    @property
    def frozen_backbone(self) -> bool:
        return any(not branch.trainable for branch in self.branches.values())

    def _images(self, obs: dict[str, torch.Tensor], name: str) -> torch.Tensor:
        if name not in obs:
            raise UserError(
                f"visual encoder needs observation '{name}'; got {sorted(obs)} "
                f"(set visual.modalities to the ones the environment provides)"
            )
        images = obs[name]
        if images.dim() < 4 or images.shape[-1] != MODALITIES[name]:
            raise UserError(
                f"observation '{name}' must be (..., H, W, {MODALITIES[name]}), got {tuple(images.shape)}"
            )
        return images

    def forward(self, obs: dict[str, torch.Tensor]) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        return {name: _flat(branch, self._images(obs, name), 3) for name, branch in self.branches.items()}

    def frozen_features(self, obs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """{modality: frozen backbone map (..., C, grid, grid), or the images of a trainable branch}."""
        out = {}
        for name, branch in self.branches.items():
            images = self._images(obs, name)
            if branch.trainable:
                out[name] = images
            else:
                with torch.no_grad():
                    out[name] = _flat(branch.feature_map, images, 3)
        return out

    def from_frozen_features(
        self, features: dict[str, torch.Tensor]
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        return {
            name: _flat(branch, features[name], 3)
            if branch.trainable
            else _flat(branch.heads, features[name], 3)
            for name, branch in self.branches.items()
        }


# --- backbones ---------------------------------------------------------------------------------


class SimpleCNN(nn.Module):
    """VLN-CE's SimpleRGBCNN / SimpleDepthCNN convolutions (8x8/4, 4x4/2, 3x3/1): cheap enough to
    train from scratch on CPU at 64x64, where the final map is 4x4."""

    KERNELS, STRIDES = (8, 4, 3), (4, 2, 1)

    def __init__(self, in_channels: int, channels: Sequence[int]) -> None:
        super().__init__()
        if len(channels) != 3:
            raise UserError(f"visual channels={list(channels)}: SimpleCNN takes three conv widths")
        layers: list[nn.Module] = []
        for width, kernel, stride in zip(channels, self.KERNELS, self.STRIDES, strict=True):
            layers += [nn.Conv2d(in_channels, width, kernel, stride), nn.ReLU(True)]
            in_channels = width
        self.net = nn.Sequential(*layers)
        self.out_channels = channels[-1]
        size = 1
        for kernel, stride in reversed(list(zip(self.KERNELS, self.STRIDES, strict=True))):
            size = (size - 1) * stride + kernel
        self.min_size = size

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if min(x.shape[-2:]) < self.min_size:
            raise UserError(
                f"SimpleCNN needs images of at least {self.min_size}x{self.min_size}, "
                f"got {tuple(x.shape[-2:])}"
            )
        return self.net(x)


def _conv(in_planes: int, out_planes: int, kernel: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(in_planes, out_planes, kernel, stride=stride, padding=kernel // 2, bias=False)


class _Bottleneck(nn.Module):
    expansion = 4

    def __init__(
        self, inplanes: int, planes: int, ngroups: int, stride: int, downsample: nn.Module | None
    ) -> None:
        super().__init__()
        out = planes * self.expansion
        # Attribute names and layer order match habitat-baselines' DD-PPO ResNet, so its released
        # depth checkpoints load with strict key checking.
        self.convs = nn.Sequential(
            _conv(inplanes, planes, 1),
            nn.GroupNorm(ngroups, planes),
            nn.ReLU(True),
            _conv(planes, planes, 3, stride),
            nn.GroupNorm(ngroups, planes),
            nn.ReLU(True),
            _conv(planes, out, 1),
            nn.GroupNorm(ngroups, out),
        )
        self.downsample = downsample
        self.relu = nn.ReLU(True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(self.convs(x) + identity)


class _BasicBlock(nn.Module):
    expansion = 1

    def __init__(
        self, inplanes: int, planes: int, ngroups: int, stride: int, downsample: nn.Module | None
    ) -> None:
        super().__init__()
        self.convs = nn.Sequential(
            _conv(inplanes, planes, 3, stride),
            nn.GroupNorm(ngroups, planes),
            nn.ReLU(True),
            _conv(planes, planes, 3),
            nn.GroupNorm(ngroups, planes),
        )
        self.downsample = downsample
        self.relu = nn.ReLU(True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(self.convs(x) + identity)


_RESNETS: dict[str, tuple[type[nn.Module], tuple[int, int, int, int]]] = {
    "resnet18": (_BasicBlock, (2, 2, 2, 2)),
    "resnet50": (_Bottleneck, (3, 4, 6, 3)),
}


class _GroupNormResNet(nn.Module):
    def __init__(self, in_channels: int, baseplanes: int, ngroups: int, arch: str) -> None:
        super().__init__()
        block, depths = _RESNETS[arch]
        self.conv1 = nn.Sequential(
            nn.Conv2d(in_channels, baseplanes, 7, stride=2, padding=3, bias=False),
            nn.GroupNorm(ngroups, baseplanes),
            nn.ReLU(True),
        )
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        inplanes = baseplanes
        for stage, depth in enumerate(depths):
            planes, stride = baseplanes * 2**stage, (1 if stage == 0 else 2)
            out = planes * block.expansion
            downsample = None
            if stride != 1 or inplanes != out:
                downsample = nn.Sequential(_conv(inplanes, out, 1, stride), nn.GroupNorm(ngroups, out))
            blocks = [block(inplanes, planes, ngroups, stride, downsample)]
            blocks += [block(out, planes, ngroups, 1, None) for _ in range(depth - 1)]
            setattr(self, f"layer{stage + 1}", nn.Sequential(*blocks))
            inplanes = out
        self.final_channels = inplanes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.conv1(x))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class DepthResNet(nn.Module):
    """DD-PPO's depth encoder (VLN-CE's VlnResnetDepthEncoder backbone): input halved by average
    pooling, a GroupNorm ResNet (ngroups = baseplanes / 2), then a 3x3 compression conv. At
    256x256 and 128 compression channels the output is 128 x 4 x 4 = 2048, DD-PPO's size."""

    def __init__(self, *, arch: str, baseplanes: int, compression_channels: int, input_pool: bool) -> None:
        super().__init__()
        if arch not in _RESNETS:
            raise UserError(f"visual.backbone={arch!r}: expected one of {', '.join(_RESNETS)}")
        ngroups = max(1, baseplanes // 2)
        if baseplanes % ngroups:
            raise UserError(
                f"visual.baseplanes={baseplanes}: must be divisible by its half "
                "(GroupNorm uses baseplanes // 2 groups)"
            )
        self.input_pool = input_pool
        self.backbone = _GroupNormResNet(1, baseplanes, ngroups, arch)
        self.compression = nn.Sequential(
            nn.Conv2d(self.backbone.final_channels, compression_channels, 3, padding=1, bias=False),
            nn.GroupNorm(1, compression_channels),
            nn.ReLU(True),
        )
        self.out_channels = compression_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.input_pool:
            x = F.avg_pool2d(x, 2)
        return self.compression(self.backbone(x))


def load_depth_checkpoint(module: DepthResNet, path: Path) -> None:
    """Accepts a DD-PPO checkpoint (``{"state_dict": {"actor_critic.net.visual_encoder.…"}}``),
    a plain state dict of this module, or a safetensors file."""
    if not path.is_file():
        raise UserError(f"visual.checkpoint={path}: file not found")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state: Any = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, foreign pickle, wrong format: all unusable the same way
        hint = ""
        if "weights_only" in str(exc) or "Unsupported global" in str(exc):
            hint = (
                "; it pickles Python objects (DD-PPO checkpoints include their config): on a trusted "
                "machine re-save just the tensors with torch.save({'state_dict': ckpt['state_dict']}, out)"
            )
        raise UserError(
            f"visual.checkpoint={path}: cannot read it as a weights-only torch checkpoint "
            f"(truncated or not a checkpoint?): {str(exc).splitlines()[0]}{hint}"
        ) from exc
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise UserError(f"visual.checkpoint={path}: expected a state dict, got {type(state).__name__}")
    weights = {}
    for key, value in state.items():
        parts = key.split(".")
        if "visual_encoder" in parts:  # DD-PPO: <prefix>.visual_encoder.<our key>
            parts = parts[parts.index("visual_encoder") + 1 :]
        if parts and parts[0] in {"backbone", "compression"}:
            weights[".".join(parts)] = value
    try:
        module.load_state_dict(weights, strict=True)
    except RuntimeError as exc:
        detail = " ".join(line.strip() for line in str(exc).splitlines()[:2])
        raise UserError(
            f"visual.checkpoint={path}: does not match visual.backbone/baseplanes/"
            f"compression_channels: {detail}"
        ) from exc


def torchvision_resnet(arch: str, weights: str) -> tuple[nn.Module, int]:
    """ImageNet ResNet without its classifier and global pool: (B, C, H/32, W/32)."""
    try:
        import torchvision.models as models
    except ImportError as exc:
        raise UserError("visual=resnet needs torchvision: pip install vln[vision]") from exc
    except Exception as exc:  # a build for another torch or CUDA fails while registering its operators
        raise UserError(
            f"visual=resnet: torchvision is installed but does not load with torch {torch.__version__} "
            f"({str(exc).splitlines()[0]}); pip install vln[vision] with the matching build"
        ) from exc
    if arch not in {"resnet18", "resnet34", "resnet50", "resnet101"}:
        raise UserError(f"visual.arch={arch!r}: expected resnet18, resnet34, resnet50 or resnet101")
    net = getattr(models, arch)(weights=None)
    if weights:
        path = Path(weights).expanduser()
        if not path.is_file():
            raise UserError(
                f"visual.weights={path}: file not found (torchvision's ImageNet file, e.g. "
                f"{arch}-*.pth, copied from a machine with network access)"
            )
        try:
            if path.suffix == ".safetensors":
                from safetensors.torch import load_file

                state = load_file(str(path))
            else:
                state = torch.load(path, map_location="cpu", weights_only=True)
            net.load_state_dict(state, strict=True)
        except Exception as exc:
            raise UserError(
                f"visual.weights={path}: not {arch} ImageNet weights ({str(exc).splitlines()[0]})"
            ) from exc
    return nn.Sequential(*list(net.children())[:-2]), net.fc.in_features


# --- factories ---------------------------------------------------------------------------------


def _modalities(cfg: Any) -> list[str]:
    names = list(cfg.modalities)
    unknown = [m for m in names if m not in MODALITIES]
    if unknown or not names:
        raise UserError(f"visual.modalities={names}: choose from {sorted(MODALITIES)}")
    return names


def _cnn_branch(modality: str, cfg: Any, channels: Sequence[int], size: int) -> Branch:
    backbone = SimpleCNN(MODALITIES[modality], channels)
    return Branch(modality, backbone, backbone.out_channels, size, cfg.grid)


def build_cnn(cfg: Any, **_: Any) -> VisualEncoder:
    sizes = {"rgb": cfg.rgb_size, "depth": cfg.depth_size}
    return VisualEncoder({m: _cnn_branch(m, cfg, cfg.channels, sizes[m]) for m in _modalities(cfg)})


def build_resnet(cfg: Any, **_: Any) -> VisualEncoder:
    branches = {}
    for modality in _modalities(cfg):
        if modality == "rgb":
            backbone, channels = torchvision_resnet(cfg.arch, cfg.weights)
            trainable = cfg.trainable if cfg.trainable is not None else not cfg.weights
            normalize = (IMAGENET_MEAN, IMAGENET_STD) if cfg.normalize else None
            branches[modality] = Branch(
                modality, backbone, channels, cfg.rgb_size, cfg.grid, trainable=trainable, normalize=normalize
            )
        else:
            branches[modality] = _cnn_branch(modality, cfg, cfg.depth_channels, cfg.depth_size)
    return VisualEncoder(branches)


def build_depth(cfg: Any, **_: Any) -> VisualEncoder:
    branches = {}
    for modality in _modalities(cfg):
        if modality == "depth":
            backbone = DepthResNet(
                arch=cfg.backbone,
                baseplanes=cfg.baseplanes,
                compression_channels=cfg.compression_channels,
                input_pool=cfg.input_pool,
            )
            if cfg.checkpoint:
                load_depth_checkpoint(backbone, Path(cfg.checkpoint).expanduser())
            trainable = cfg.trainable if cfg.trainable is not None else not cfg.checkpoint
            branches[modality] = Branch(
                modality, backbone, backbone.out_channels, cfg.depth_size, cfg.grid, trainable=trainable
            )
        else:
            branches[modality] = _cnn_branch(modality, cfg, cfg.rgb_channels, cfg.rgb_size)
    return VisualEncoder(branches)


def build_efficientnet(cfg: Any, **_: Any) -> VisualEncoder:
    from vln.plugins.encoders.efficientnet import MEAN, STD, EfficientNetLite0, load_imagenet_weights

    branches = {}
    for modality in _modalities(cfg):
        if modality == "rgb":
            backbone = EfficientNetLite0(cfg.output_stride)
            if cfg.weights:
                load_imagenet_weights(backbone, Path(cfg.weights).expanduser())
            trainable = cfg.trainable if cfg.trainable is not None else not cfg.weights
            branches[modality] = Branch(modality, backbone, backbone.out_channels, cfg.rgb_size, cfg.grid,
                                        trainable=trainable, normalize=(MEAN, STD))
        else:
            branches[modality] = _cnn_branch(modality, cfg, cfg.depth_channels, cfg.depth_size)
    return VisualEncoder(branches)
