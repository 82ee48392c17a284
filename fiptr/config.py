"""Typed, frozen configuration of the FipTR model and its training, with presets per dataset preset.

Defaults are the paper's / the released code's where they fit a CPU; the presets shrink widths and counts, with
the reason beside each.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

from simdata.config import check_numbers

# The config's kinds, as types (mypy checks literals against them) and as tuples (the run-time checks and flags)
EncoderKind = Literal["bevdet4d", "bevformer"]
BackboneKind = Literal["resnet-scratch", "efficientnet-lite0"]
Input = Literal["cameras", "oracle-bev"]
MatchingMode = Literal["multi", "single", "none"]
MaskLoss = Literal["focal", "bce"]
Amp = Literal["none", "bf16", "auto"]  # train.amp; what "auto" means on a machine: fiptr.precision
PredictorKind = Literal["attention", "cnn", "rnn"]
ModelKind = Literal["fiptr", "dense"]  # the model families (fiptr.models)
ENCODERS: tuple[str, ...] = get_args(EncoderKind)
BACKBONES: tuple[str, ...] = get_args(BackboneKind)
INPUTS: tuple[str, ...] = get_args(Input)
MATCHING: tuple[str, ...] = get_args(MatchingMode)
MASK_LOSSES: tuple[str, ...] = get_args(MaskLoss)
AMPS: tuple[str, ...] = get_args(Amp)
PREDICTOR_KINDS: tuple[str, ...] = get_args(PredictorKind)
MODELS: tuple[str, ...] = get_args(ModelKind)


@dataclass(frozen=True)
class EncoderConfig:
    """Temporal BEV encoder: camera backbone + LSS + ego-motion aligned fusion, or the oracle-bev CNN."""

    kind: EncoderKind = "bevdet4d"
    input: Input = "cameras"
    # "resnet-scratch": the ResNet-style backbone below, from random weights; "efficientnet-lite0": ImageNet
    # weights from pip (fiptr.model.encoder.efficientnet), its BatchNorm statistics kept unless told otherwise,
    # and its stem and first `backbone_frozen_stages` stages (of 7) not trained (both fields: Lite0 only)
    backbone: BackboneKind = "resnet-scratch"
    backbone_frozen_bn: bool = True
    backbone_frozen_stages: int = 0
    backbone_channels: tuple[int, ...] = (32, 64, 128, 256)  # resnet-scratch's stage widths (strides 4..32)
    backbone_blocks: tuple[int, ...] = (1, 1, 2, 1)
    neck_channels: int = 128  # image features after the neck, at feature_stride
    feature_stride: int = 16  # the map LSS lifts: 16 as the released FPN_LSS, or 8 (finer rays on small images)
    bev_channels: int = 64  # per-frame BEV features out of LSS
    depth_min_m: float = 1.0
    depth_max_m: float = 60.0
    depth_bins: int = 59
    depth_supervision: bool = False  # BEVDepth's idea: supervise the depth distribution with rendered depth
    # kind "bevformer": encoder layers per input frame, the ego heights of each BEV query's pillar points, and
    # the queries' grid as a divisor of the label grid (F0 is upsampled bilinearly to the label grid)
    bevformer_layers: int = 2
    pillar_heights_m: tuple[float, ...] = (0.5, 1.5, 2.5, 3.5)
    bevformer_stride: int = 1

    def __post_init__(self) -> None:
        check_numbers(self, "model.encoder.", positive=("backbone_channels", "backbone_blocks", "neck_channels",
                      "bev_channels", "depth_bins", "bevformer_layers", "bevformer_stride"),
                      non_negative=("backbone_frozen_stages",))  # fmt: skip
        if self.kind not in ENCODERS:
            raise ValueError(f"encoder.kind must be one of {', '.join(ENCODERS)}, got {self.kind!r}")
        if self.input not in INPUTS:
            raise ValueError(f"encoder.input must be one of {', '.join(INPUTS)}, got {self.input!r}")
        if self.backbone not in BACKBONES:
            raise ValueError(f"encoder.backbone must be one of {', '.join(BACKBONES)}, got {self.backbone!r}")
        if self.backbone_frozen_stages > 7:  # EfficientNet-Lite0's stages (efficientnet.STAGES)
            raise ValueError(f"encoder.backbone_frozen_stages must lie in 0..7, got {self.backbone_frozen_stages}")
        if self.feature_stride not in (8, 16):
            raise ValueError(f"encoder.feature_stride must be 8 or 16, got {self.feature_stride}")
        if len(self.backbone_channels) != len(self.backbone_blocks):
            raise ValueError("encoder.backbone_channels and encoder.backbone_blocks must have the same length")
        if not 0 < self.depth_min_m < self.depth_max_m or self.depth_bins < 2:
            raise ValueError("encoder depth range must satisfy 0 < depth_min_m < depth_max_m and depth_bins >= 2")


@dataclass(frozen=True)
class PredictorConfig:
    """Future BEV predictor: "attention" is the paper's (unified future queries, per-step flow CNNs and FADA or
    vanilla deformable attention layers); "cnn" and "rnn" are the convolutional ones of its Table 2
    (fiptr.model.conv_predictors), which read only `kind`."""

    kind: PredictorKind = "attention"
    layers: int = 4  # per future step
    heads: int = 8
    points: int = 4
    ffn_dim: int = 512
    dropout: float = 0.1
    use_flow: bool = True  # False: vanilla deformable attention (the ablation)
    share_flow_cnn: bool = False  # ablation: one flow CNN for every step

    def __post_init__(self) -> None:
        check_numbers(self, "model.predictor.", positive=("layers", "heads", "points", "ffn_dim"),
                      fractions=("dropout",))  # fmt: skip
        if self.kind not in PREDICTOR_KINDS:
            raise ValueError(f"predictor.kind must be one of {', '.join(PREDICTOR_KINDS)}, got {self.kind!r}")


@dataclass(frozen=True)
class DecoderConfig:
    """Instance masks decoder: instance queries, deformable DETR decoder, class/box heads, per-frame masks."""

    queries: int = 500
    layers: int = 6
    heads: int = 8
    points: int = 4
    ffn_dim: int = 512
    dropout: float = 0.1
    share_mask_heads: bool = False  # ablation: one context CNN and one query MLP for every frame
    # Not in the released code: a fixed sine positional encoding added to F0 where the decoder reads it. Without
    # it, oracle-bev F0 is translation invariant and one query's mask covers identical cars far apart.
    f0_positional: bool = True
    # Not in the paper, a convergence aid: start the queries at the peaks of an objectness heatmap on F0 (two-stage
    # query selection, fiptr.model.query_selection) instead of at learned reference points.
    query_selection: bool = False

    def __post_init__(self) -> None:
        check_numbers(self, "model.decoder.", positive=("queries", "layers", "heads", "points", "ffn_dim"),
                      fractions=("dropout",))  # fmt: skip


@dataclass(frozen=True)
class MatcherConfig:
    """Future instance matching (Hungarian): focal class cost + L1 box cost + dice summed over frames."""

    mode: MatchingMode = "multi"  # "single": dice at t = 0 only; "none": detection cost only
    cost_class: float = 2.0
    cost_box: float = 0.25
    cost_dice: float = 1.0

    def __post_init__(self) -> None:
        check_numbers(self, "model.matcher.", non_negative=("cost_class", "cost_box", "cost_dice"))
        if self.mode not in MATCHING:
            raise ValueError(f"matcher.mode must be one of {', '.join(MATCHING)}, got {self.mode!r}")


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (the released code's defaults), applied in one place (fiptr.model.losses.weighted_sum)."""

    mask_loss: MaskLoss = "focal"
    cls: float = 2.0
    box: float = 0.25
    mask: float = 10.0
    dice: float = 1.0
    flow: float = 0.1
    depth: float = 1.0
    # Not in the paper: BCE + dice of a 1x1-conv occupancy head on F0 (t = 0), a dense signal for a camera
    # encoder trained from scratch, where the set losses reach F0 only through matched queries. Camera track
    # only (the oracle-bev input is that occupancy); 0 = no head.
    bev_seg: float = 0.0
    objectness: float = 1.0  # the heatmap of decoder.query_selection (no term without it)
    aux: bool = True  # detection losses on the earlier decoder layers

    def __post_init__(self) -> None:
        check_numbers(self, "model.loss.", non_negative=("cls", "box", "mask", "dice", "flow", "depth", "bev_seg",
                      "objectness"))  # fmt: skip
        if self.mask_loss not in MASK_LOSSES:
            raise ValueError(f"loss.mask_loss must be one of {', '.join(MASK_LOSSES)}, got {self.mask_loss!r}")


@dataclass(frozen=True)
class DenseConfig:
    """The dense baseline (model kind "dense", FIERY / PowerBEV style): its targets and its post-processing."""

    centre_sigma_m: float = 1.5  # the centerness Gaussian's sigma (FIERY: 3 cells of 0.5 m)
    seg_pos_weight: float = 2.0  # vehicle cells weigh twice background in the segmentation loss (FIERY)
    seg_top_k_ratio: float = 0.25  # the segmentation loss averages the hardest quarter of each frame's cells (FIERY)
    centre_threshold: float = 0.1  # post-processing: centres are local maxima of centerness above this
    nms_kernel: int = 3  # cells, the max-pool window of the centre NMS
    max_centres: int = 100
    match_distance_cells: float = 3.0  # an instance keeps its id when its flow-warped centre lands this close

    def __post_init__(self) -> None:
        check_numbers(self, "model.dense.", positive=("centre_sigma_m", "seg_pos_weight",
                      "nms_kernel", "max_centres", "match_distance_cells"),
                      fractions=("seg_top_k_ratio", "centre_threshold"))  # fmt: skip
        if self.seg_top_k_ratio == 0:
            raise ValueError("model.dense.seg_top_k_ratio must be a finite number in (0, 1], got 0.0")


@dataclass(frozen=True)
class ModelConfig:
    kind: ModelKind = "fiptr"  # "dense": the dense baseline (same encoder and predictor, dense heads, post-processing)
    embed_dim: int = 256
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    predictor: PredictorConfig = field(default_factory=PredictorConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    matcher: MatcherConfig = field(default_factory=MatcherConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    dense: DenseConfig = field(default_factory=DenseConfig)
    mask_threshold: float = 0.3  # inference: a cell is foreground where max_q score_q * sigmoid(mask_q) > this
    # The predictor and decoder run on the label grid pooled by this factor; mask logits and flow are upsampled
    # back to the label grid. 1 is the paper's design; 2 quarters their cost for the CPU presets (measured on
    # small/oracle-bev in 15 min: VPQ 23.5/9.6 near/far, against 17.0/5.4 with full-resolution mask heads).
    bev_stride: int = 1

    def __post_init__(self) -> None:
        check_numbers(self, "model.", positive=("embed_dim", "bev_stride"), fractions=("mask_threshold",))
        if self.kind not in MODELS:
            raise ValueError(f"model.kind must be one of {', '.join(MODELS)}, got {self.kind!r}")
        for name, heads in (("predictor", self.predictor.heads), ("decoder", self.decoder.heads)):
            if self.embed_dim % heads:
                raise ValueError(f"embed_dim {self.embed_dim} must be divisible by {name}.heads {heads}")


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000
    batch_size: int = 8
    lr: float = 2e-4
    weight_decay: float = 0.01
    backbone_lr_mult: float = 0.1  # a pretrained backbone trains at lr times this
    grad_clip: float = 35.0
    warmup_steps: int = 500
    min_lr_ratio: float = 1e-3
    log_every: int = 10
    val_every: int = 1000
    val_samples: int = 64  # validation IoU/VPQ on this many val samples (all of them at the end)
    workers: int = 2
    seed: int = 0
    amp: Amp = "none"  # "bf16": autocast on CPU and GPU; "auto": bf16 where the hardware has it (fiptr.precision)
    # How the step runs, not what it computes (the losses agree to float rounding): convolutions in channels-last
    # memory format (oneDNN's own layout: the camera track's step is ~15 % faster on CPU, oracle-bev unchanged)
    # and AdamW's fused kernel (one call for all parameters: 7 ms instead of 110 ms per step on CPU).
    channels_last: bool = True
    fused_adamw: bool = True
    # Stop once validation VPQ (the mean of near and far) has not beaten its best for this many validations in a
    # row (the plateau of a learning curve); 0 trains all `steps`.
    patience: int = 0

    def __post_init__(self) -> None:
        check_numbers(self, "train.", positive=("steps", "batch_size", "lr", "grad_clip", "log_every", "val_every",
                      "val_samples"), fractions=("min_lr_ratio",), non_negative=("weight_decay", "backbone_lr_mult",
                      "warmup_steps", "workers", "seed", "patience"))  # fmt: skip
        if self.amp not in AMPS:
            raise ValueError(f"train.amp must be 'none', 'bf16' or 'auto', got {self.amp!r}")


@dataclass(frozen=True)
class RunConfig:
    """What `fiptr train` resolves and stores in the checkpoint."""

    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


def _small_model(**encoder: object) -> ModelConfig:
    return ModelConfig(
        embed_dim=64,
        encoder=dataclasses.replace(EncoderConfig(), **encoder),  # type: ignore[arg-type]
        # no dropout in the 100 x 100 predictor: drawing its masks cost ~0.7 s of a 2.5 s step on this CPU
        predictor=PredictorConfig(layers=2, heads=4, points=4, ffn_dim=128, dropout=0.0),
        decoder=DecoderConfig(queries=60, layers=3, heads=4, points=4, ffn_dim=128),
        # The camera track from scratch, measured on val at step 500 of 1,000: IoU near 0.2 with depth supervision
        # alone, 10.1 with the auxiliary occupancy loss too (0.1 with neither after all 1,000 steps).
        loss=LossConfig(bev_seg=1.0),
        bev_stride=2,  # predictor and decoder at 50 x 50 (2 m cells): most of a training step's cost
    )


RUN_PRESETS: dict[str, RunConfig] = {
    # Seconds per step on a laptop CPU: tests and CI.
    "tiny": RunConfig(
        model=ModelConfig(
            embed_dim=32,
            encoder=EncoderConfig(
                backbone_channels=(8, 16, 32, 32),
                backbone_blocks=(1, 1, 1, 1),
                neck_channels=32,
                bev_channels=16,
                depth_bins=16,
            ),
            predictor=PredictorConfig(layers=1, heads=4, points=2, ffn_dim=64),
            decoder=DecoderConfig(queries=20, layers=2, heads=4, points=2, ffn_dim=64),
        ),
        train=TrainConfig(steps=30, batch_size=2, warmup_steps=5, log_every=5, val_every=15, val_samples=4, workers=0),
    ),
    # The CPU benchmark (100 x 100 grid at 1 m): 64 channels, 60 queries (samples hold ~11 targets, at most ~35),
    # 2 FADA layers per step and 3 decoder layers, so a step of 4 samples stays near a few seconds on 2 cores.
    "small": RunConfig(
        model=_small_model(
            backbone_channels=(16, 32, 64, 128),
            neck_channels=64,
            bev_channels=32,
            depth_bins=30,
            depth_supervision=True,
            # BEVFormer's queries on the predictor's 50 x 50 grid: at 100 x 100 a step of 4 took 12 s
            # (0.32 samples/s, 6.7 GiB) on this CPU, 12x the LSS encoder's
            bevformer_stride=2,
        ),  # fmt: skip
        # 4,000 steps of 4 (~6 epochs): the oracle-bev learning curves flatten there (results/
        # small-plateau); lr 6e-4 reached VPQ 23.5/9.6 (near/far) in 1,000 steps where the paper's 2e-4 (tuned for
        # 20 epochs) reached 14.4/4.2. bf16 autocast: 1.3x the samples/s of fp32 on a CPU with AMX and no worse
        # after 1,000 steps (IoU 38.6/35.1 vs fp32's 30.1/28.6); without AMX (avx512 only) fp32 is 1.6x faster
        # (2x on the camera track), hence "auto".
        train=TrainConfig(
            steps=4000, batch_size=4, lr=6e-4, warmup_steps=100, val_every=250, val_samples=64, amp="auto"
        ),
    ),
    # The paper's sizes (200 x 200 at 0.5 m, 256 channels, 500 queries, 6 + 4 x 4 layers), for a GPU.
    "paper": RunConfig(
        model=ModelConfig(),
        train=TrainConfig(steps=60000, batch_size=8, warmup_steps=500, val_every=5000, val_samples=500),
    ),
}


def resolve_run_config(preset: str, *, input: Input = "cameras", encoder: EncoderKind = "bevdet4d",
                       steps: int | None = None, sets: Sequence[str] = ()) -> RunConfig:  # fmt: skip
    """The config `fiptr train --preset P --input I --encoder E [--steps N] [--set K=V ...]` trains: the
    preset, then the flags, then the overrides in order (so `--set` wins)."""
    from simdata.config import apply_overrides

    run = RUN_PRESETS[preset]
    encoder_cfg = dataclasses.replace(run.model.encoder, input=input, kind=encoder)
    run = dataclasses.replace(run, model=dataclasses.replace(run.model, encoder=encoder_cfg))
    if steps is not None:
        run = dataclasses.replace(run, train=dataclasses.replace(run.train, steps=steps))
    return apply_overrides(run, list(sets))


def read_run_config(path: Path) -> RunConfig:
    """The run config in JSON file `path` (`simdata.config.to_dict` of a RunConfig: what a benchmark writes for its
    child `fiptr train --config`, or a checkpoint's "config"); errors name the file."""
    import json

    from simdata.config import from_dict

    try:
        data = json.loads(Path(path).read_text())
        missing = [f.name for f in dataclasses.fields(RunConfig) if not isinstance(data, dict) or f.name not in data]
        if missing:  # a hand-written partial file would train the defaults unawares
            raise ValueError(f"expected every section of a run config, {', '.join(missing)} missing")
        return from_dict(RunConfig, data)
    except FileNotFoundError:
        raise ValueError(f"{path}: no such run config file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError, TypeError) as e:
        raise ValueError(f"{path}: not a run config: {e}") from None
