"""`SetCriterion` term by term, and `weighted_sum`, on small hand-built batches."""

from __future__ import annotations

import math

import pytest
import torch

from fiptr.config import LossConfig, MatcherConfig
from fiptr.model.box_coder import CODE_WEIGHTS
from fiptr.model.losses import (
    SetCriterion,
    bev_segmentation_loss,
    build_set_criterion,
    flow_loss,
    sigmoid_focal_loss,
    weighted_sum,
)
from fiptr.model.matcher import FutureInstanceMatcher

K, Q, T, H, W = 3, 5, 3, 6, 6
T_OUT = T - 1
BIG = 20.0  # logit magnitude of a "certain" prediction: sigmoid(20) = 1 - 2e-9
SLOTS = [[3, 0], [1, 4, 2]]  # query that predicts target g of each sample
DET_KEYS = ("loss_cls", "loss_box", "loss_cls_0", "loss_box_0")
MASK_KEYS = ("loss_mask", "loss_dice")


def make_targets(gen: torch.Generator, sizes=(2, 3)) -> list[dict[str, torch.Tensor]]:
    targets = []
    for G in sizes:
        masks = torch.rand(G, T, H, W, generator=gen) > 0.5
        targets.append({"labels": torch.randint(0, K, (G,), generator=gen), "boxes": torch.rand(G, 10), "masks": masks})
    return targets


def grad_of(leaf: torch.Tensor) -> torch.Tensor:
    """`leaf.grad`, which backward must have filled (read through a call, so that setting `leaf.grad = None`
    between two backward passes does not leave the type checker thinking it is still None)."""
    assert leaf.grad is not None
    return leaf.grad


def make_flow(gen: torch.Generator, B: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    flow = torch.randn(B, T_OUT, 2, H, W, generator=gen) * 2
    mask = torch.rand(B, T_OUT, H, W, generator=gen) > 0.7
    return flow, mask


def perfect_outputs(gen: torch.Generator, targets, flow, flow_mask) -> dict:
    """Outputs whose SLOTS queries predict their targets exactly and whose other queries say "no object"."""
    B = len(targets)
    logits = torch.full((B, Q, K), -BIG)
    boxes = torch.rand(B, Q, 10, generator=gen)
    masks = torch.randn(B, Q, T, H, W, generator=gen) * 3
    for b, (tgt, slots) in enumerate(zip(targets, SLOTS)):
        for g, q in enumerate(slots[: len(tgt["labels"])]):
            logits[b, q, tgt["labels"][g]] = BIG
            boxes[b, q] = tgt["boxes"][g]
            masks[b, q] = (tgt["masks"][g].float() * 2 - 1) * BIG
    pred_flow = torch.where(flow_mask[:, :, None], flow, torch.zeros_like(flow))
    aux = {"pred_logits": logits.clone(), "pred_boxes": boxes.clone()}
    return {
        "pred_logits": logits,
        "pred_boxes": boxes,
        "pred_masks": masks,
        "pred_flow": pred_flow,
        "aux_outputs": [aux],
    }


def criterion(**kw) -> SetCriterion:
    return SetCriterion(num_classes=K, matcher=FutureInstanceMatcher(), **kw)


def test_focal_loss_equals_the_textbook_form():
    gen = torch.Generator().manual_seed(9)
    x = torch.randn(1000, generator=gen) * 8
    y = (torch.rand(1000, generator=gen) > 0.5).float()
    p = x.sigmoid()
    ce = torch.nn.functional.binary_cross_entropy_with_logits(x, y, reduction="none")
    p_t = p * y + (1 - p) * (1 - y)
    textbook = (0.25 * y + 0.75 * (1 - y)) * (1 - p_t) ** 2 * ce
    torch.testing.assert_close(sigmoid_focal_loss(x, y), textbook, rtol=1e-5, atol=1e-7)


@pytest.fixture
def batch():
    gen = torch.Generator().manual_seed(0)
    targets = make_targets(gen)
    flow, flow_mask = make_flow(gen)
    return gen, targets, flow, flow_mask, perfect_outputs(gen, targets, flow, flow_mask)


@pytest.mark.parametrize("mask_loss", ["focal", "bce"])
def test_perfect_prediction_is_near_zero_and_wrong_one_is_not(batch, mask_loss):
    _, targets, flow, flow_mask, outputs = batch
    crit = criterion(mask_loss=mask_loss)
    losses = crit(outputs, targets, flow=flow, flow_mask=flow_mask)
    assert set(losses) == {*DET_KEYS, *MASK_KEYS, "loss_flow"}
    assert [rows.tolist() for rows, _ in crit.last_indices] == [sorted(s) for s in SLOTS]
    for key, value in losses.items():
        assert value.item() < 1e-4, key

    wrong = {
        "pred_logits": -outputs["pred_logits"],
        "pred_boxes": outputs["pred_boxes"] + 0.5,
        "pred_masks": -outputs["pred_masks"],
        "pred_flow": outputs["pred_flow"] + 1.0,
        "aux_outputs": [{"pred_logits": -outputs["pred_logits"], "pred_boxes": outputs["pred_boxes"] + 0.5}],
    }
    bad = crit(wrong, targets, flow=flow, flow_mask=flow_mask)
    for key, value in bad.items():
        assert value.item() > 0.1, key


def test_box_loss_uses_the_code_weights(batch):
    _, targets, _, _, outputs = batch
    shifted = dict(outputs, pred_boxes=outputs["pred_boxes"].clone())
    for b, slots in enumerate(SLOTS):
        shifted["pred_boxes"][b, slots, 8:] += 1.0  # velocity only: not in the matching cost, weight 0.2
    losses = criterion()(shifted, targets)
    assert losses["loss_box"].item() == pytest.approx(5 * 2 * CODE_WEIGHTS[8] / 5, rel=1e-5)  # 5 queries x 2 dims / 5


def test_mask_terms_use_only_matched_queries(batch):
    gen, targets, _, _, outputs = batch
    outputs = dict(outputs, pred_masks=torch.randn(2, Q, T, H, W, generator=gen) * 2)
    crit = criterion()
    base = crit(outputs, targets)
    indices = crit.last_indices

    changed = outputs["pred_masks"].clone()
    for b, (rows, _) in enumerate(indices):
        unmatched = [q for q in range(Q) if q not in rows.tolist()]
        changed[b, unmatched] = torch.randn(len(unmatched), T, H, W, generator=gen) * 10
    again = crit(dict(outputs, pred_masks=changed), targets)
    assert [r.tolist() for r, _ in crit.last_indices] == [r.tolist() for r, _ in indices]
    for key in MASK_KEYS:
        assert again[key].item() == pytest.approx(base[key].item(), rel=1e-6)

    # and the terms are, per matched (query, frame): focal mean over cells / dice with eps 1, summed, / #instances
    focal_sum, dice_sum = 0.0, 0.0
    for b, (rows, cols) in enumerate(indices):
        for q, g in zip(rows.tolist(), cols.tolist()):
            for t in range(T):
                x, y = outputs["pred_masks"][b, q, t], targets[b]["masks"][g, t].float()
                p = x.sigmoid()
                ce = torch.nn.functional.binary_cross_entropy_with_logits(x, y, reduction="none")
                p_t = p * y + (1 - p) * (1 - y)
                focal_sum += ((0.25 * y + 0.75 * (1 - y)) * (1 - p_t) ** 2 * ce).mean().item()
                dice_sum += 1 - (2 * (p * y).sum().item() + 1) / (p.sum().item() + y.sum().item() + 1)
    assert base["loss_mask"].item() == pytest.approx(focal_sum / 5, rel=1e-5)
    assert base["loss_dice"].item() == pytest.approx(dice_sum / 5, rel=1e-5)


def test_flow_loss_averages_foreground_and_background_apart():
    # one sample, 2 steps, a 1 x 3 grid; step 0 has cell 0 in the foreground, step 1 none
    pred = torch.zeros(1, 2, 2, 1, 3)
    pred[0, 0, 0, 0] = torch.tensor([2.0, 0.5, 0.0])  # dx
    pred[0, 0, 1, 0] = torch.tensor([0.0, 0.0, 1.0])  # dy
    pred[0, 1] = 3.0
    flow = torch.full((1, 2, 2, 1, 3), 255.0)  # background values must be ignored (target 0)
    flow[0, 0, :, 0, 0] = torch.tensor([0.5, 0.0])
    mask = torch.zeros(1, 2, 1, 3, dtype=torch.bool)
    mask[0, 0, 0, 0] = True
    # step 0: fg elements |1.5| -> 1.0 and 0 -> mean 0.5; bg elements 0.5 -> 0.125, 0, 0, 1 -> 0.5 -> mean 0.15625
    # step 1: no fg; bg all |3| -> 2.5
    loss = flow_loss(pred, flow, mask)
    assert loss.item() == pytest.approx(0.5 + 0.15625 + 2.5)


def test_flow_loss_without_foreground_is_finite_with_gradients():
    pred = torch.randn(2, T_OUT, 2, H, W, requires_grad=True)
    loss = flow_loss(pred, torch.zeros_like(pred), torch.zeros(2, T_OUT, H, W, dtype=torch.bool))
    loss.backward()
    assert torch.isfinite(loss) and pred.grad is not None and pred.grad.abs().sum() > 0
    exact = flow_loss(torch.zeros(1, 1, 2, H, W), torch.zeros(1, 1, 2, H, W), torch.ones(1, 1, H, W))
    assert exact.item() == 0.0


def test_empty_targets_give_finite_losses_with_zero_matched_terms(batch):
    gen, _, flow, flow_mask, outputs = batch
    empty = make_targets(gen, sizes=(0, 0))
    outputs = {k: v.requires_grad_() if isinstance(v, torch.Tensor) else v for k, v in outputs.items()}
    losses = criterion()(outputs, empty, flow=flow, flow_mask=flow_mask)
    for key in ("loss_box", "loss_box_0", *MASK_KEYS):
        assert losses[key].item() == 0.0, key
    assert all(torch.isfinite(v) for v in losses.values())
    assert losses["loss_cls"].item() > 0  # the confident positives (+20 logits) are now all wrong
    weighted_sum(losses, LossConfig()).backward()
    assert outputs["pred_masks"].grad is not None and outputs["pred_masks"].grad.abs().sum() == 0


def test_count_mean_replaces_every_normaliser(batch):
    """Under torch.distributed the counts are averaged over ranks: halving every count doubles every term."""
    gen, targets, flow, flow_mask, outputs = batch
    outputs = dict(outputs, pred_masks=torch.randn(2, Q, T, H, W, generator=gen), pred_flow=torch.randn_like(flow))
    crit = criterion()
    local = crit(outputs, targets, flow=flow, flow_mask=flow_mask)
    seen: list[torch.Tensor] = []

    def recording_identity(c: torch.Tensor) -> torch.Tensor:
        seen.append(c)
        return c

    same = crit(outputs, targets, flow=flow, flow_mask=flow_mask, count_mean=recording_identity)
    half = crit(outputs, targets, flow=flow, flow_mask=flow_mask, count_mean=lambda c: c / 2)
    assert seen[0].item() == 5  # 2 + 3 matched instances
    assert seen[1].shape == (2, flow.shape[1]) and seen[1][0].sum() == 2 * flow_mask.sum()  # fg cells, 2 channels
    for key in (*DET_KEYS, *MASK_KEYS, "loss_flow"):
        assert same[key].item() == pytest.approx(local[key].item(), rel=1e-6)
        assert half[key].item() == pytest.approx(2 * local[key].item(), rel=1e-5), key


def test_bev_segmentation_loss_by_hand():
    occupied = torch.zeros(2, 4, 4, dtype=torch.bool)
    occupied[0, 1:3, 1:3] = True  # sample 1 is empty
    perfect = torch.where(occupied, BIG, -BIG)
    assert bev_segmentation_loss(perfect, occupied).item() == pytest.approx(0.0, abs=1e-6)
    zero = torch.zeros(2, 4, 4)
    # BCE log 2 per cell; dice (1 - 1 / (8 + 4 + 1)) for sample 0 (p = 0.5 on 16 cells, 4 occupied: 2 p g = 4)
    # and 1 - 1 / (8 + 1) for sample 1, averaged over the 2 samples
    expected = math.log(2) + ((1 - 5 / 13) + (1 - 1 / 9)) / 2
    assert bev_segmentation_loss(zero, occupied).item() == pytest.approx(expected, rel=1e-6)
    # the normalisers (cells, samples) are what count_mean replaces under torch.distributed
    assert bev_segmentation_loss(zero, occupied, lambda c: c / 2).item() == pytest.approx(2 * expected, rel=1e-6)


def test_weighted_sum_applies_each_weight_once():
    losses = {
        "loss_cls": 1.0, "loss_box": 2.0, "loss_mask": 3.0, "loss_dice": 4.0, "loss_flow": 5.0,
        "loss_depth": 6.0, "loss_cls_0": 7.0, "loss_box_0": 8.0, "loss_cls_1": 9.0, "loss_bev_seg": 10.0,
    }  # fmt: skip
    losses_t = {k: torch.tensor(v) for k, v in losses.items()}
    cfg = LossConfig(cls=2.0, box=0.25, mask=10.0, dice=1.0, flow=0.1, depth=3.0, bev_seg=0.5)
    main = 2 * 1 + 0.25 * 2 + 10 * 3 + 4 + 0.1 * 5 + 3 * 6 + 0.5 * 10
    aux = 2 * 7 + 0.25 * 8 + 2 * 9
    assert weighted_sum(losses_t, cfg).item() == pytest.approx(main + aux)
    no_aux = LossConfig(cls=2.0, box=0.25, depth=3.0, bev_seg=0.5, aux=False)
    assert weighted_sum(losses_t, no_aux).item() == pytest.approx(main)
    with pytest.raises(KeyError):
        weighted_sum({"loss_surprise": torch.tensor(1.0)}, cfg)


def test_gradients_reach_every_output(batch):
    gen, targets, flow, flow_mask, _ = batch
    leaves = {
        "pred_logits": torch.randn(2, Q, K, generator=gen),
        "pred_boxes": torch.rand(2, Q, 10, generator=gen),
        "pred_masks": torch.randn(2, Q, T, H, W, generator=gen),
        "pred_flow": torch.randn(2, T_OUT, 2, H, W, generator=gen),
        "aux_logits": torch.randn(2, Q, K, generator=gen),
        "aux_boxes": torch.rand(2, Q, 10, generator=gen),
    }
    for v in leaves.values():
        v.requires_grad_()
    outputs: dict[str, object] = {k: leaves[k] for k in ("pred_logits", "pred_boxes", "pred_masks", "pred_flow")}
    outputs["aux_outputs"] = [{"pred_logits": leaves["aux_logits"], "pred_boxes": leaves["aux_boxes"]}]
    crit = build_set_criterion(MatcherConfig(), LossConfig(), num_classes=K)
    weighted_sum(crit(outputs, targets, flow=flow, flow_mask=flow_mask), LossConfig()).backward()
    for name, leaf in leaves.items():
        assert leaf.grad is not None and leaf.grad.abs().sum() > 0, name


def test_flow_target_needs_its_mask_and_labels_must_fit(batch):
    _, targets, flow, _, outputs = batch
    with pytest.raises(ValueError, match="flow_mask"):
        criterion()(outputs, targets, flow=flow)
    bad = [dict(t, labels=torch.full_like(t["labels"], K)) for t in targets]
    for mode in ("none", "multi"):  # with matching, its class cost would index past K before any loss
        with pytest.raises(ValueError, match=rf"target labels must lie in \[0, {K}\)"):
            SetCriterion(num_classes=K, matcher=FutureInstanceMatcher(mode=mode))(outputs, bad)


def test_coarse_masks_upsampled_after_matching_give_the_losses_and_gradients_of_upsampling_all():
    """FipTR in training with bev_stride 2 hands the criterion its coarse mask logits: the matched queries'
    masks upsampled there must train exactly as if every query's had been upsampled first (the old path)."""
    from fiptr.model.stride import to_label_grid as upsample_masks

    gen = torch.Generator().manual_seed(5)
    targets = make_targets(gen)
    B, Q = 2, 6
    head = {"pred_logits": torch.randn(B, Q, K, generator=gen), "pred_boxes": torch.rand(B, Q, 10, generator=gen)}
    coarse = (torch.randn(B, Q, T, H // 2, W // 2, generator=gen) * 3).requires_grad_()
    full = upsample_masks(coarse, 2)  # (B, Q, T, H, W)
    assert full.shape[-2:] == (H, W)
    # each mask upsampled on its own: picking after upsampling is upsampling after picking
    assert torch.equal(upsample_masks(coarse[1, 2:4], 2), full[1, 2:4])
    old = criterion()({**head, "pred_masks": full}, targets)
    (old["loss_mask"] + old["loss_dice"]).backward()
    grad_old, coarse.grad = grad_of(coarse).clone(), None
    new = criterion()({**head, "pred_masks": full.detach(), "pred_masks_coarse": coarse, "mask_stride": 2}, targets)
    (new["loss_mask"] + new["loss_dice"]).backward()
    assert old.keys() == new.keys()
    for k in old:
        torch.testing.assert_close(new[k], old[k], rtol=1e-6, atol=0.0, msg=k)
    torch.testing.assert_close(coarse.grad, grad_old, rtol=1e-5, atol=1e-9)
    assert grad_of(coarse).abs().sum() > 0
