"""What each `fiptr-bench --suite NAME` runs: entries (a model on a track with config overrides, or a reference
predictor) and how many seeds, with the paper's nuScenes numbers beside them for orientation.

An entry's overrides are `fiptr train --set` strings; its name is the folder of its runs, so names never change
once a suite has been run (a resumed suite finds its finished runs by name).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from fiptr.baselines.reference import ReferenceName
    from fiptr.config import Input, RunConfig


@dataclass(frozen=True)
class Entry:
    """One row of a table.

    reference: None for a trained entry (trained per seed, then scored on the test split; which model family is
        its config's model.kind, so the dense baseline is an entry with `model.kind=dense`), or the name of a
        reference predictor, which needs no training and no seed.
    track: the input of a trained entry ("cameras" or "oracle-bev").
    overrides: `fiptr train --set` strings.
    steps_scale: training steps as a multiple of the preset's (when the suite or the command sets none).
    paper: the paper's nuScenes numbers for this row, {"iou_near", "iou_far", "vpq_near", "vpq_far"} (percent).
    """

    name: str
    reference: ReferenceName | None = None
    track: Input = "oracle-bev"
    overrides: tuple[str, ...] = ()
    steps_scale: float = 1.0
    paper: dict[str, float] = field(default_factory=dict)

    @property
    def trained(self) -> bool:
        return self.reference is None

    def run_config(self, preset: str, seed: int, steps: int | None = None) -> RunConfig:
        """What this entry trains with `seed`: the preset on its track, `steps` (None: the preset's, times
        steps_scale), then the overrides, which win (`fiptr train --set`)."""
        from fiptr.config import RUN_PRESETS, resolve_run_config

        if steps is None and self.steps_scale != 1.0:
            steps = round(RUN_PRESETS[preset].train.steps * self.steps_scale)
        sets = [f"train.seed={seed}", *self.overrides]
        return resolve_run_config(preset, input=self.track, steps=steps, sets=sets)


@dataclass(frozen=True)
class Suite:
    name: str
    title: str
    entries: tuple[Entry, ...]
    seeds: int = 1  # seeds per trained entry
    steps: int | None = None  # None: the preset's train.steps
    detection: bool = False  # the tables add the box branch's mAP and mAVE


def _paper(iou_near: float, iou_far: float, vpq_near: float, vpq_far: float) -> dict[str, float]:
    return {"iou_near": iou_near, "iou_far": iou_far, "vpq_near": vpq_near, "vpq_far": vpq_far}


# The paper's numbers (nuScenes val): Table 1 for FipTR-T (Swin-T, BEVDet4D-style encoder), the model of its
# ablations (Tables 2, 4, 5); our `shared-mask-heads` shares the context CNN and the instance-query MLP together,
# where the paper's Table 4 shares them one at a time (context CNN: 48.7 / 30.6 / 41.9 / 26.0).
FIPTR_T = _paper(59.0, 36.6, 53.3, 33.6)
# The dense baseline's row: BEVerse-T, the dense model with FipTR-T's encoder and backbone (the paper's deltas
# for FipTR-T are against it); ours has PowerBEV's kind of CNN predictor and FIERY's heads and post-processing.
DENSE = ("model.kind=dense", "model.predictor.kind=cnn")
BEVERSE_T = _paper(57.7, 35.9, 48.8, 29.7)
BEVFORMER = ("model.encoder.kind=bevformer",)
VANILLA_DA = ("model.predictor.use_flow=false",)
# The camera track trains as long as oracle-bev, `small`'s 4,000 steps (issue 20): at 2,000 its validation VPQ was
# still rising (docs/experiments.md), and a camera step costs ~1.4x an oracle-bev one.
CAMERA_STEPS = 1.0
# Two-stage query selection (fiptr.model.query_selection) is not the paper's: the main table trains FipTR with
# it beside the paper's learned queries, which every other entry keeps.
QUERY_SELECTION = ("model.decoder.query_selection=true",)
MAIN = Suite(
    "main",
    "Main result (paper Table 1)",
    (
        Entry("static", reference="static"),
        Entry("constant-velocity", reference="constant-velocity"),
        # constant velocity as the oracle-bev track's input allows it: measured on the past occupancy
        Entry("occupancy-velocity", reference="occupancy-velocity"),
        Entry("fiptr-oracle-bev", track="oracle-bev"),
        Entry("dense-oracle-bev", track="oracle-bev", overrides=DENSE),
        Entry("fiptr-oracle-bev-query-selection", track="oracle-bev", overrides=QUERY_SELECTION),
        Entry("fiptr-cameras", track="cameras", steps_scale=CAMERA_STEPS, paper=FIPTR_T),
        Entry("dense-cameras", track="cameras", overrides=DENSE, steps_scale=CAMERA_STEPS, paper=BEVERSE_T),
        Entry("fiptr-cameras-query-selection", track="cameras", overrides=QUERY_SELECTION, steps_scale=CAMERA_STEPS),
        # the paper's lower block: FipTR-R50 with the BEVFormer encoder
        Entry(
            "fiptr-bevformer",
            track="cameras",
            overrides=BEVFORMER,
            steps_scale=CAMERA_STEPS,
            paper=_paper(57.6, 33.6, 50.1, 30.6),
        ),  # fmt: skip
    ),
    seeds=3,
)
PREDICTOR = Suite(
    "predictor",
    "Future BEV predictor (paper Table 2)",
    (
        Entry("rnn", overrides=("model.predictor.kind=rnn",), paper=_paper(51.8, 30.2, 46.7, 27.7)),
        Entry("cnn", overrides=("model.predictor.kind=cnn",), paper=_paper(58.8, 36.8, 52.4, 33.0)),
        Entry("deformable-attention", overrides=VANILLA_DA, paper=_paper(57.8, 36.4, 52.5, 33.3)),
        Entry("fada", overrides=("model.predictor.use_flow=true",), paper=FIPTR_T),
    ),
    seeds=3,
)
ENCODERS = Suite(
    "encoders",
    "Vanilla and flow-aware deformable attention with each temporal BEV encoder (paper Table 3)",
    (
        Entry(
            "bevdet4d-da",
            track="cameras",
            overrides=VANILLA_DA,
            steps_scale=CAMERA_STEPS,
            paper=_paper(60.9, 40.4, 55.8, 36.9),
        ),  # paper: FipTR-S
        Entry("bevdet4d-fada", track="cameras", steps_scale=CAMERA_STEPS, paper=_paper(61.7, 40.4, 56.1, 37.0)),
        Entry(
            "bevformer-da",
            track="cameras",
            overrides=BEVFORMER + VANILLA_DA,
            steps_scale=CAMERA_STEPS,
            paper=_paper(62.0, 40.8, 56.6, 37.6),
        ),  # paper: FipTR-R101  # fmt: skip
        Entry(
            "bevformer-fada",
            track="cameras",
            overrides=BEVFORMER,
            steps_scale=CAMERA_STEPS,
            paper=_paper(62.9, 40.7, 57.2, 37.8),
        ),
    ),
    seeds=2,
)
SHARED = Suite(
    "shared",
    "Per-frame modules shared across time or not (paper Table 4)",
    (
        Entry(
            "shared-mask-heads",
            overrides=("model.decoder.share_mask_heads=true",),
            paper=_paper(58.4, 36.2, 52.5, 32.6),
        ),  # paper: instance query shared  # fmt: skip
        Entry(
            "shared-flow-cnn", overrides=("model.predictor.share_flow_cnn=true",), paper=_paper(57.1, 26.2, 51.9, 30.2)
        ),
        Entry("none-shared", paper=FIPTR_T),
    ),
    seeds=3,
)
MATCHING = Suite(
    "matching",
    "Future instance matching (paper Table 5)",
    (
        Entry("box-only", overrides=("model.matcher.mode=none",), paper=_paper(52.6, 30.2, 48.2, 28.8)),
        Entry("single-frame-mask", overrides=("model.matcher.mode=single",), paper=_paper(58.2, 36.3, 51.1, 31.7)),
        Entry("multi-frame-mask", overrides=("model.matcher.mode=multi",), paper=FIPTR_T),
    ),
    seeds=3,
)
BRANCHES = Suite(
    "branches",
    "Box and mask branch (paper Table 6; its IoU is the near range's, its VPQ the far range's)",
    (
        Entry(
            "without-box-branch",
            overrides=("model.matcher.cost_box=0", "model.loss.box=0"),
            paper={"iou_near": 5.2, "vpq_far": 1.1},
        ),  # fmt: skip
        Entry(
            "without-mask-branch",
            overrides=("model.matcher.mode=none", "model.loss.mask=0", "model.loss.dice=0"),
            paper={"map": 24.6, "mave": 0.78},
        ),  # fmt: skip
        Entry("box-and-mask-branch", paper={"iou_near": 59.0, "vpq_far": 33.6, "map": 24.4, "mave": 0.51}),
    ),
    seeds=3,
    detection=True,
)
ABLATIONS = (PREDICTOR, ENCODERS, SHARED, MATCHING, BRANCHES)
# The camera track with EfficientNet-Lite0's ImageNet weights (its stem and stride-2/4 stages frozen) against the
# backbone trained from scratch, each for about an hour on the 2-core CPU with nothing beside it: a pretrained step
# costs ~1.9x a scratch one (docs/model.md; 1.5x alone with two threads, docs/experiments.md), so 800 steps
# against 1,500. With and without the auxiliary occupancy loss, which the scratch backbone needed to learn at all at
# model revision 1 (at revision 2 it does not: docs/experiments.md).
# The BEVFormer pair trains the same 800 steps each: its question is the curve's shape (from scratch it takes off
# only after 750-1,000 steps), not the hour.
LITE0 = ("model.encoder.backbone=efficientnet-lite0", "model.encoder.backbone_frozen_stages=2")
NO_AUX = ("model.loss.bev_seg=0",)
SCRATCH_HOUR, LITE0_HOUR = 0.375, 0.2
PRETRAINED = Suite(
    "pretrained",
    "An ImageNet-pretrained camera backbone (EfficientNet-Lite0) against one trained from scratch, ~1 h each",
    (
        Entry("scratch", track="cameras", steps_scale=SCRATCH_HOUR),
        Entry("lite0", track="cameras", overrides=LITE0, steps_scale=LITE0_HOUR),
        Entry("scratch-no-aux", track="cameras", overrides=NO_AUX, steps_scale=SCRATCH_HOUR),
        Entry("lite0-no-aux", track="cameras", overrides=LITE0 + NO_AUX, steps_scale=LITE0_HOUR),
        Entry("bevformer-scratch", track="cameras", overrides=BEVFORMER, steps_scale=LITE0_HOUR),
        Entry("bevformer-lite0", track="cameras", overrides=BEVFORMER + LITE0, steps_scale=LITE0_HOUR),
    ),
    seeds=3,
)


def tiny_suite() -> Suite:
    """Every suite's distinct entries (the same track and overrides run once), a few steps each: the end-to-end
    check the tests run."""
    from fiptr.config import RUN_PRESETS
    from simdata.config import apply_overrides, to_dict

    entries, seen = [], []
    for suite in (MAIN, *ABLATIONS, PRETRAINED):
        for e in suite.entries:
            key = (e.reference, e.track, to_dict(apply_overrides(RUN_PRESETS["tiny"], list(e.overrides))))
            if key not in seen:
                seen.append(key)
                name = e.name if suite is MAIN else f"{suite.name}/{e.name}"
                entries.append(Entry(name, reference=e.reference, track=e.track, overrides=e.overrides))
    return Suite("tiny", "Every suite's entries (a few steps each, tiny preset)", tuple(entries), seeds=1, steps=4)


# measured, not trained: benchmarks.speed_suite.run_speed_suite runs benchmarks.model_speed's rows and the generator
SPEED = Suite("speed", "Speed and memory", ())
SUITES: dict[str, Suite] = {s.name: s for s in (MAIN, *ABLATIONS, PRETRAINED, SPEED)} | {"tiny": tiny_suite()}
