"""FipTR as a whole on the tiny preset: shapes, gradients everywhere, overfitting one batch, the decoder alone."""

import dataclasses
import functools
from typing import cast

import pytest
import torch

from fiptr.config import RUN_PRESETS
from fiptr.model.decoder import InstanceMasksDecoder
from fiptr.model.fiptr import build_fiptr, build_targets
from fiptr.model.losses import bev_segmentation_loss, build_set_criterion, weighted_sum
from simdata.config import CLASSES, DATA_PRESETS
from simdata.dataset import SimBEVDataset, collate

DATA = DATA_PRESETS["tiny"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from simdata.generate import generate_dataset

    root = tmp_path_factory.mktemp("model") / "ds"
    cfg = dataclasses.replace(DATA, episodes=3)
    generate_dataset(cfg, root, workers=1, progress=False)
    return SimBEVDataset(root, "train")


def batch_of(dataset, n=2):
    return collate([dataset[i] for i in range(n)])


def model_cfg(input_="cameras", query_selection=False, **loss):
    cfg = RUN_PRESETS["tiny"].model
    return dataclasses.replace(
        cfg,
        encoder=dataclasses.replace(cfg.encoder, input=input_, depth_supervision=input_ == "cameras"),
        decoder=dataclasses.replace(cfg.decoder, query_selection=query_selection),
        loss=dataclasses.replace(cfg.loss, **loss),
    )


def losses_of(model, cfg, batch, grid):
    out = model(batch)
    criterion = build_set_criterion(
        cfg.matcher, cfg.loss, num_classes=len(CLASSES), bev_range=(-50.0, 50.0, -50.0, 50.0)
    )
    terms = criterion(out, build_targets(batch), flow=batch["flow"][:, 1:], flow_mask=batch["flow_mask"][:, 1:])
    if "depth_logits" in out:
        from fiptr.model.encoder import depth_loss

        e = cfg.encoder
        terms["loss_depth"] = depth_loss(
            out["depth_logits"], batch["depth"], depth_min_m=e.depth_min_m, depth_max_m=e.depth_max_m
        )
    if "bev_seg_logits" in out:
        terms["loss_bev_seg"] = bev_segmentation_loss(out["bev_seg_logits"], batch["instance"][:, 0] > 0)
    return out, terms, weighted_sum(terms, cfg.loss)


@pytest.mark.parametrize("input_, query_selection", [("cameras", False), ("oracle-bev", False), ("oracle-bev", True)])
def test_forward_shapes_and_every_parameter_gets_a_gradient(dataset, input_, query_selection):
    torch.manual_seed(0)
    cfg = model_cfg(input_, query_selection, bev_seg=1.0)
    model = build_fiptr(cfg, dataset.config)
    assert (model.bev_seg_head is not None) == (input_ == "cameras")  # oracle-bev's input is that occupancy
    batch = batch_of(dataset)
    out, terms, total = losses_of(model, cfg, batch, dataset.grid)
    B, Q, T, H, W = 2, cfg.decoder.queries, 5, 80, 80
    assert out["pred_logits"].shape == (B, Q, len(CLASSES))
    assert out["pred_boxes"].shape == (B, Q, 10)
    assert out["pred_masks"].shape == (B, Q, T, H, W)
    assert out["pred_flow"].shape == (B, 4, 2, H, W)
    assert ("bev_seg_logits" in out) == (input_ == "cameras") and terms.keys() >= {"loss_flow", "loss_dice"}
    assert ("loss_objectness" in terms) == query_selection
    assert len(out["aux_outputs"]) == cfg.decoder.layers - 1
    assert torch.isfinite(total)
    total.backward()
    assert not [n for n, p in model.named_parameters() if p.grad is None]
    # zero-initialised box outputs (as Deformable DETR) block the gradient of the layers below them at init:
    # after one step every parameter must receive a non-zero gradient
    torch.optim.SGD(model.parameters(), lr=1e-3).step()
    model.zero_grad()
    losses_of(model, cfg, batch, dataset.grid)[2].backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f"parameters without gradient: {missing[:8]}"


def test_overfitting_one_batch_lowers_the_loss_by_a_large_margin(dataset):
    torch.manual_seed(0)
    cfg = model_cfg("oracle-bev")
    model = build_fiptr(cfg, dataset.config)
    batch = batch_of(dataset)
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-3)
    first = None
    for _ in range(40):
        _, _, total = losses_of(model, cfg, batch, dataset.grid)
        first = first if first is not None else total.item()
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    assert first is not None
    assert total.item() < 0.5 * first, (first, total.item())


def test_bev_stride_predicts_on_a_coarser_grid_and_returns_label_grid_outputs(dataset):
    torch.manual_seed(0)
    cfg = dataclasses.replace(model_cfg("oracle-bev"), bev_stride=2)
    model = build_fiptr(cfg, dataset.config)
    assert cast(torch.Tensor, model.predictor.future_queries).shape[0] == 40 * 40
    out = model(batch_of(dataset))
    assert out["pred_masks"].shape[-2:] == (80, 80) and out["pred_flow"].shape[-2:] == (80, 80)
    with pytest.raises(ValueError, match="must divide"):
        build_fiptr(dataclasses.replace(cfg, bev_stride=3), dataset.config)


def test_shared_mask_heads_are_one_module():
    make_decoder = functools.partial(
        InstanceMasksDecoder,
        embed_dim=16,
        num_queries=4,
        num_classes=3,
        frames=5,
        layers=2,
        heads=4,
        points=2,
        ffn_dim=32,
        bev_hw=(6, 7),
        bev_range=(-50.0, 50.0, -40.0, 30.0),
    )
    shared = make_decoder(share_mask_heads=True)
    separate = make_decoder()
    n = sum(p.numel() for p in shared.mask_heads[0].parameters())
    assert sum(p.numel() for p in separate.parameters()) - sum(p.numel() for p in shared.parameters()) == 4 * n
    out = shared(torch.randn(2, 5, 16, 6, 7))
    assert out["pred_masks"].shape == (2, 4, 5, 6, 7)
    # boxes' centres are reference points in metres: inside the BEV range
    x, y = out["pred_boxes"][..., 0], out["pred_boxes"][..., 1]
    assert ((x > -50) & (x < 50) & (y > -40) & (y < 30)).all()
