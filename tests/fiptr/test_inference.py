"""`predict_instances` and `decode_detections` on crafted logits with hand-worked answers."""

from __future__ import annotations

import math

import pytest
import torch

from fiptr.model.box_coder import encode_boxes
from fiptr.model.inference import decode_detections, predict_instances


def logit(p: float) -> float:
    return math.log(p / (1 - p))


def test_overlap_goes_to_the_higher_score_times_probability_and_low_cells_to_background():
    # one frame of 1 x 3 cells, two queries with class scores 0.9 and 0.6
    logits = torch.tensor([[[logit(0.9), -5.0, -5.0], [-5.0, logit(0.6), -5.0]]])  # (1, 2, 3)
    masks = torch.tensor(
        [
            [logit(0.5), logit(0.9), logit(0.2)],  # query 0: P = 0.45, 0.81, 0.18
            [logit(0.9), logit(0.9), logit(0.45)],  # query 1: P = 0.54, 0.54, 0.27
        ]
    ).reshape(1, 2, 1, 1, 3)
    ids = predict_instances(logits, masks, threshold=0.3)
    assert ids.dtype == torch.int64 and ids.shape == (1, 1, 1, 3)
    assert ids.flatten().tolist() == [2, 1, 0]  # 0.54 > 0.45; 0.81 > 0.54; 0.27 < 0.3
    assert predict_instances(logits, masks, threshold=0.6).flatten().tolist() == [0, 1, 0]


def test_a_query_keeps_its_id_over_frames():
    T, H, W = 4, 5, 5
    masks = torch.full((1, 3, T, H, W), -10.0)
    for t in range(T):  # query 2 moves one column per frame
        masks[0, 2, t, 1, t] = 10.0
    logits = torch.full((1, 3, 3), 5.0)
    ids = predict_instances(logits, masks)
    for t in range(T):
        assert torch.nonzero(ids[0, t]).tolist() == [[1, t]]
        assert ids[0, t, 1, t] == 3  # query index 2 + 1 in every frame


def test_low_class_score_suppresses_a_confident_mask():
    masks = torch.full((2, 1, 1, 2, 2), 10.0)  # sigmoid = 0.99995 everywhere
    logits = torch.tensor([[[logit(0.2), logit(0.1), -9.0]], [[logit(0.1), logit(0.8), -9.0]]])  # (2, 1, 3)
    ids = predict_instances(logits, masks, threshold=0.3)
    assert ids[0].eq(0).all()  # score 0.2 x 1 < 0.3
    assert ids[1].eq(1).all()  # its best class (0.8) counts, whichever class it is


def test_no_queries_give_background():
    assert predict_instances(torch.zeros(2, 0, 3), torch.zeros(2, 0, 3, 4, 4)).eq(0).all()


def test_decode_detections_keeps_scored_queries_sorted_and_decodes_boxes():
    boxes = torch.tensor([[10.0, -5.0, 0.8, 4.5, 1.9, 1.6, 0.3, 2.0, 0.0], [0.0, 0.0, 1.0, 10.0, 2.5, 3.0, -1.0, 0, 0]])
    codes = encode_boxes(boxes)[None].repeat(1, 2, 1)[:, [0, 1, 0]]  # (1, 3, 10): queries 0 and 2 equal
    logits = torch.tensor([[[logit(0.4), -9.0, -9.0], [-9.0, -9.0, logit(0.95)], [logit(0.05), -9.0, -9.0]]])
    (det,) = decode_detections(logits, codes, score_threshold=0.3)
    assert det["queries"].tolist() == [1, 0]
    assert det["labels"].tolist() == [2, 0]
    assert det["scores"].tolist() == pytest.approx([0.95, 0.4])
    torch.testing.assert_close(det["boxes"], boxes[[1, 0]], atol=1e-5, rtol=1e-5)
    assert len(decode_detections(logits, codes, score_threshold=0.99)[0]["boxes"]) == 0
