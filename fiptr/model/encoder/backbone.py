"""Camera image features: the backbone (a ResNet-style one trained from scratch, or EfficientNet-Lite0 with
ImageNet weights: fiptr.model.encoder.efficientnet) and the FPN_LSS-style neck. Both backbones give maps at strides
4, 8, 16 and 32 and name their widths in `channels`.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from fiptr.config import EncoderConfig
from fiptr.model.encoder import efficientnet as lite
from simdata.dataset import IMAGE_MEAN, IMAGE_STD

STRIDES = (4, 8, 16, 32)


def conv_bn_relu(in_channels: int, out_channels: int, *, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    """conv3x3 (no bias, BN follows) -> BN -> ReLU; padding keeps the size at stride 1."""
    return nn.Sequential(
        nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(inplace=True),
    )


class BasicBlock(nn.Module):
    """ResNet's two-conv residual block; a 1x1 conv + BN projects the shortcut when the shape changes.

    [B, in_channels, H, W] -> [B, out_channels, ceil(H / stride), ceil(W / stride)].
    """

    def __init__(self, in_channels: int, out_channels: int, *, stride: int = 1, dilation: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=dilation, dilation=dilation,
                               bias=False)  # fmt: skip
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = self.bn2(self.conv2(y))
        return F.relu(y + self.shortcut(x), inplace=True)


class ImageBackbone(nn.Module):
    """What the camera encoders know of a backbone: forward(images [B, 3, h, w], 0..255, uint8 as the samples hold
    them or float) -> maps at STRIDES, of widths `channels`; each backbone normalises its input as its weights
    expect, on the device. `pretrained` says its weights start from pretraining (the run layer trains those at
    train.backbone_lr_mult times the learning rate: InstancePredictionModel.pretrained_parameters)."""

    channels: tuple[int, ...]
    pretrained = False
    mean: torch.Tensor
    std: torch.Tensor

    def scale_input(self, mean: tuple[float, ...], std: tuple[float, ...]) -> None:
        """The per-channel mean and std (of 0..255 pixels) that `normalised` takes the input to zero and one by."""
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)

    def normalised(self, images: torch.Tensor) -> torch.Tensor:
        """images [B, 3, h, w] in 0..255 (uint8 or float) -> float32, scaled as the weights expect."""
        return (images.float() - self.mean) / self.std


class ResNetBackbone(ImageBackbone):
    """A two-conv stride-4 stem and four stages of BasicBlocks at strides 4, 8, 16, 32.

    Args:
        channels: the four stage widths; the stem has the first.
        blocks: BasicBlocks per stage.

    forward: images [B, 3, h, w] in 0..255, normalised with ImageNet's mean and std (simdata.dataset.IMAGE_MEAN,
    IMAGE_STD) -> list of four maps [B, channels[i], ceil(h / s), ceil(w / s)], s = 4, 8, 16, 32.
    """

    def __init__(self, channels: tuple[int, ...], blocks: tuple[int, ...]) -> None:
        super().__init__()
        self.scale_input(tuple(IMAGE_MEAN.tolist()), tuple(IMAGE_STD.tolist()))
        if len(channels) != len(STRIDES) or len(blocks) != len(STRIDES):
            raise ValueError(f"the backbone has {len(STRIDES)} stages (strides {STRIDES}), got {len(channels)} widths")
        if min(blocks) < 1:
            raise ValueError(f"every backbone stage needs at least one block, got {blocks}")
        self.channels = tuple(channels)
        # Two 3x3 stride-2 convs instead of ResNet's conv7x7/2 + maxpool: at these narrow widths the 7x7 stem
        # alone was about a third of the backbone's FLOPs. Its receptive field (7 px instead of 11) is made up
        # by the stride-4 blocks.
        stem_width = max(channels[0] // 2, 8)
        self.stem = nn.Sequential(
            conv_bn_relu(3, stem_width, stride=2), conv_bn_relu(stem_width, channels[0], stride=2)
        )
        stages = []
        in_channels = channels[0]
        for i, (width, count) in enumerate(zip(channels, blocks)):
            stride = 1 if i == 0 else 2  # the stem already reached stride 4
            layers = [BasicBlock(in_channels, width, stride=stride)]
            layers += [BasicBlock(width, width) for _ in range(count - 1)]
            stages.append(nn.Sequential(*layers))
            in_channels = width
        self.stages = nn.ModuleList(stages)

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(self.normalised(images))
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


def build_backbone(cfg: EncoderConfig) -> ImageBackbone:
    """The backbone cfg.backbone names."""
    if cfg.backbone == "efficientnet-lite0":
        return PretrainedLite0Backbone(frozen_bn=cfg.backbone_frozen_bn, frozen_stages=cfg.backbone_frozen_stages)
    return ResNetBackbone(cfg.backbone_channels, cfg.backbone_blocks)


class PretrainedLite0Backbone(ImageBackbone):
    """EfficientNet-Lite0 with its ImageNet weights, for the dataset's images in 0..255, which it scales as the
    weights expect: (x - 127.5) / 128 (efficientnet.INPUT_MEAN, INPUT_STD).

    Args:
        frozen_bn: keep ImageNet's BatchNorm statistics (as detection and BEV models fine-tune a pretrained
            backbone: mmdet's norm_eval), folded into each convolution's weight and a new bias, which then train
            in that folded form (as separate layers they cost half of the trunk's CPU time).
        frozen_stages: the stem and this many of the first stages keep their ImageNet weights and run without
            gradient, their BatchNorm (if not folded) in eval mode (2: everything at strides 2 and 4, the
            costliest part of a training step on a CPU).
        load_weights: False leaves the random init (tests of shapes; a checkpoint's weights replace them anyway).

    forward: images [B, 3, h, w] -> four maps [B, channels[i], ceil(h / s), ceil(w / s)], s = 4, 8, 16, 32.
    """

    pretrained = True
    channels = lite.CHANNELS

    def __init__(self, *, frozen_bn: bool = True, frozen_stages: int = 0, load_weights: bool = True) -> None:
        super().__init__()
        self.trunk = lite.EfficientNetLite0()
        if load_weights:
            lite.load_imagenet_weights(self.trunk)
        if frozen_bn:
            lite.fold_batchnorm(self.trunk)
        self.frozen_stages = frozen_stages
        self.frozen = self.trunk.freeze(frozen_stages)
        self.scale_input(lite.INPUT_MEAN, lite.INPUT_STD)

    def train(self, mode: bool = True) -> PretrainedLite0Backbone:
        super().train(mode)
        for module in self.frozen:  # batch statistics would change what "frozen" computes
            module.eval()
        return self

    def forward(self, images: torch.Tensor) -> list[torch.Tensor]:
        return self.trunk(self.normalised(images), frozen_stages=self.frozen_stages)


def feature_size(image_hw: tuple[int, int], stride: int) -> tuple[int, int]:
    """(h, w) of the backbone map at `stride`: each stride-2 conv of either backbone gives ceil(size / 2)."""
    h, w = image_hw
    return -(-h // stride), -(-w // stride)


class LSSNeck(nn.Module):
    """FPN_LSS (inverse): upsample the coarser maps to the finest one's size, concatenate, two conv-BN-ReLU.

    Args:
        in_channels: channels of the maps it is given, finest first (e.g. stride 16 and 32, or 8, 16 and 32).
        out_channels: channels out.

    forward: maps [B, in_channels[i], h_i, w_i] -> [B, out_channels, h_0, w_0].
    """

    def __init__(self, in_channels: tuple[int, ...], out_channels: int) -> None:
        super().__init__()
        self.fuse = nn.Sequential(
            conv_bn_relu(sum(in_channels), out_channels), conv_bn_relu(out_channels, out_channels)
        )

    def forward(self, *maps: torch.Tensor) -> torch.Tensor:
        # Resize to the finest map's size rather than x2: a side that is not a multiple of 32 breaks h32 = h16 / 2.
        size = maps[0].shape[-2:]
        ups = [F.interpolate(m, size=size, mode="bilinear", align_corners=True) for m in maps[1:]]
        return self.fuse(torch.cat([maps[0], *ups], dim=1))  # (B, out_channels, h_0, w_0)
