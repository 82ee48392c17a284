"""The instance masks decoder alone, overfitted on a crafted F0: what each of its fixes of 2026-12 buys.

F0 holds identical blobs far apart (a vehicle of the oracle track is a blob of the same occupancy wherever it is).
"""

import math

import pytest
import torch

from fiptr.config import LossConfig
from fiptr.model.box_coder import decode_boxes, encode_boxes
from fiptr.model.decoder import InstanceMasksDecoder
from fiptr.model.losses import SetCriterion, weighted_sum
from fiptr.model.matcher import FutureInstanceMatcher
from fiptr.model.position import sine_positional_encoding

H = W = 32
RES_M = 2.0
RANGE = (-32.0, 32.0, -32.0, 32.0)  # (x_min, x_max, y_min, y_max) in metres: 2 m cells
BLOBS = [(8, 8), (8, 24), (24, 16)]  # (row, col) of each 3 x 3 blob's centre cell


def crafted_scene(channels=32, seed=0):
    """F0 [1, 1, C, H, W] with three identical blobs, and their targets (labels, 10-d box codes, masks [G, 1, H, W])."""
    gen = torch.Generator().manual_seed(seed)
    signature = torch.randn(channels, 1, 1, generator=gen)
    f0 = torch.zeros(channels, H, W)
    masks = torch.zeros(len(BLOBS), 1, H, W, dtype=torch.bool)
    boxes = []
    for g, (r, c) in enumerate(BLOBS):
        f0[:, r - 1 : r + 2, c - 1 : c + 2] = signature
        masks[g, 0, r - 1 : r + 2, c - 1 : c + 2] = True
        x, y = RANGE[0] + (c + 0.5) * RES_M, RANGE[2] + (r + 0.5) * RES_M
        boxes.append([x, y, 0.8, 6.0, 6.0, 1.6, 0.0, 0.0, 0.0])
    target = {"labels": torch.zeros(len(BLOBS), dtype=torch.int64), "boxes": encode_boxes(torch.tensor(boxes)),
              "masks": masks}  # fmt: skip
    return f0[None, None], target


def overfit(*, f0_positional, steps=150, channels=32):
    torch.manual_seed(0)
    decoder = InstanceMasksDecoder(embed_dim=channels, num_queries=10, num_classes=3, frames=1, layers=2, heads=4,
                                   points=2, ffn_dim=64, dropout=0.0, bev_hw=(H, W), bev_range=RANGE,
                                   f0_positional=f0_positional)  # fmt: skip
    criterion = SetCriterion(num_classes=3, matcher=FutureInstanceMatcher())
    f0, target = crafted_scene(channels)
    optimizer = torch.optim.AdamW(decoder.parameters(), lr=2e-3)
    for _ in range(steps):
        total = weighted_sum(criterion(decoder(f0), [target]), LossConfig())
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
    with torch.no_grad():
        out = decoder(f0)
        src, tgt = criterion.matcher(out, [target])[0]
    return out, target, src, tgt


@pytest.fixture(scope="module")
def overfitted():
    return overfit(f0_positional=True)


def test_regression_matched_query_centre_is_within_a_cell_of_its_target(overfitted):
    # The box code used to hold centres normalised to [0, 1] while the L1 cost and loss kept the released weights,
    # meant for metres: position was ~100x too weak to steer matching or the box head (median 19 m off on small).
    out, target, src, tgt = overfitted
    pred = decode_boxes(out["pred_boxes"][0, src])[:, :2]
    true = decode_boxes(target["boxes"][tgt])[:, :2]
    assert len(src) == len(BLOBS)
    assert (pred - true).norm(dim=-1).max() < RES_M, (pred, true)


def test_regression_no_query_mask_covers_two_identical_blobs_far_apart(overfitted):
    # Without a positional encoding on F0, a query's mask logit at a cell depends on F0 around it only, so identical
    # blobs get identical logits and one query's mask lights them all (1,380 of 2,622 far cars lost that way on small).
    out, target, src, tgt = overfitted
    prob = out["pred_masks"][0, :, 0].sigmoid() > 0.5  # (Q, H, W)
    for q, g in zip(src.tolist(), tgt.tolist()):
        own = target["masks"][g, 0]
        others = target["masks"][:, 0].any(0) & ~own
        assert prob[q][own].float().mean() > 0.8, f"query {q} misses its blob {g}"
        assert not prob[q][others].any(), f"query {q}'s mask covers another blob than {g}"


def test_without_positional_encoding_identical_blobs_get_identical_mask_logits():
    # the mechanism of the fault above, exactly: no amount of training separates them
    out, *_ = overfit(f0_positional=False, steps=5)
    logits = out["pred_masks"][0, :, 0]  # (Q, H, W)
    (r0, c0), (r1, c1) = BLOBS[0], BLOBS[2]
    torch.testing.assert_close(logits[:, r0 - 1 : r0 + 2, c0 - 1 : c0 + 2], logits[:, r1 - 1 : r1 + 2, c1 - 1 : c1 + 2])


def test_sine_positional_encoding_matches_hand_computed_values():
    pe = sine_positional_encoding(4, 8, 8)  # (C, H, W): channels 0..3 encode y, 4..7 x
    assert pe.shape == (8, 4, 8)
    y = (2 + 0.5) / 4 * 2 * math.pi  # row 2
    x = (5 + 0.5) / 8 * 2 * math.pi  # column 5
    expected_y = [math.sin(y), math.cos(y), math.sin(y / 100), math.cos(y / 100)]  # 10000 ** (2 * (k // 2) / 4)
    expected_x = [math.sin(x), math.cos(x), math.sin(x / 100), math.cos(x / 100)]
    torch.testing.assert_close(pe[:, 2, 5], torch.tensor(expected_y + expected_x))
    assert torch.equal(pe[:4, 2, 0], pe[:4, 2, 7]) and torch.equal(pe[4:, 0, 5], pe[4:, 3, 5])
    with pytest.raises(ValueError, match="divisible by 4"):
        sine_positional_encoding(4, 4, 6)


def test_first_reference_points_spread_over_the_whole_grid():
    # xavier init of the reference layer (Deformable DETR); PyTorch's default kept them near the centre
    torch.manual_seed(0)
    decoder = InstanceMasksDecoder(embed_dim=64, num_queries=60, num_classes=3, frames=1, layers=1, heads=4, points=2,
                                   ffn_dim=64, bev_hw=(H, W), bev_range=RANGE)  # fmt: skip
    assert decoder.reference is not None
    with torch.no_grad():
        ref = decoder.reference(decoder.query_embed.weight[:, :64]).sigmoid()  # (Q, 2) normalised (x, y)
    assert ref.min() < 0.1 and ref.max() > 0.9, ref.aminmax()


def test_box_centres_and_mask_logits_are_fp32_under_autocast():
    torch.manual_seed(0)
    decoder = InstanceMasksDecoder(embed_dim=32, num_queries=5, num_classes=3, frames=2, layers=2, heads=4, points=2,
                                   ffn_dim=64, bev_hw=(H, W), bev_range=RANGE)  # fmt: skip
    features = torch.randn(1, 2, 32, H, W)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = decoder(features)
    assert out["pred_boxes"].dtype == out["pred_masks"].dtype == torch.float32
    assert all(aux["pred_boxes"].dtype == torch.float32 for aux in out["aux_outputs"])
    # a bf16 centre in metres would step by 0.25 m at 32 m; fp32 ones are not on that lattice
    centres = out["pred_boxes"][0, :, :2]
    assert not torch.equal(centres, centres.bfloat16().float())
