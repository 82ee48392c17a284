"""Two-stage query selection: CenterNet targets by hand, peaks picked before other cells, and the decoder's
queries starting on the objects once the heatmap has learned them."""

import math

import pytest
import torch
from torch import nn

from fiptr.config import LossConfig
from fiptr.model.decoder import InstanceMasksDecoder
from fiptr.model.losses import SetCriterion, weighted_sum
from fiptr.model.matcher import FutureInstanceMatcher
from fiptr.model.query_selection import QuerySelection, objectness_loss, objectness_targets
from tests.fiptr.test_decoder import BLOBS, RANGE, H, W, crafted_scene


def test_objectness_targets_by_hand():
    # a 4 x 4 grid of 1 m cells over [0, 4) m; a centre at (x, y) = (1.5, 2.5) m is the centre of cell (row 2, col 1)
    heat = objectness_targets([torch.tensor([[1.5, 2.5]])], (0.0, 4.0, 0.0, 4.0), (4, 4), sigma=1.0)[0]
    assert heat[2, 1] == 1.0
    assert heat[2, 2] == pytest.approx(math.exp(-0.5)) and heat[1, 1] == pytest.approx(math.exp(-0.5))
    assert heat[0, 3] == pytest.approx(math.exp(-(4 + 4) / 2))
    assert objectness_targets([torch.zeros(0, 2)], (0.0, 4.0, 0.0, 4.0), (4, 4)).eq(0).all()


def test_objectness_loss_is_lowest_for_the_target_heatmap():
    heat = objectness_targets([torch.tensor([[1.5, 2.5]])], (0.0, 4.0, 0.0, 4.0), (4, 4))
    good = torch.where(heat == 1, torch.tensor(8.0), torch.tensor(-8.0))
    bad = torch.where(heat == 1, torch.tensor(-8.0), torch.tensor(8.0))
    assert objectness_loss(good, heat, 1.0) < 0.01 < objectness_loss(bad, heat, 1.0)


class FixedMap(nn.Module):
    def __init__(self, logits):
        super().__init__()
        self.logits = logits

    def forward(self, f0):
        return self.logits[None, None].expand(len(f0), 1, -1, -1)


def test_selection_takes_the_peaks_first_then_the_best_other_cells():
    sel = QuerySelection(embed_dim=8, num_queries=3)
    logits = -5.0 + 0.01 * torch.arange(30.0).view(5, 6)  # a ramp: no peak of its own (no plateau either)
    logits[1, 1], logits[1, 2] = 3.0, 2.5  # a peak and its lower neighbour (suppressed by the 3 x 3 NMS)
    logits[3, 4] = 1.0  # a weaker, separate peak
    logits[0, 5] = 0.5  # another peak
    sel.heatmap = nn.Sequential(FixedMap(logits))  # wrapped: `heatmap` is declared an nn.Sequential
    _, reference, pos = sel(torch.zeros(2, 8, 5, 6), torch.zeros(1, 8, 5, 6))
    cells = [(round(y * 5 - 0.5), round(x * 6 - 0.5)) for x, y in reference[0].tolist()]
    assert cells == [(1, 1), (3, 4), (0, 5)]  # (1, 2) is not a peak; three peaks fill the three queries
    sel.num_queries = 4
    _, reference, _ = sel(torch.zeros(1, 8, 5, 6), torch.zeros(1, 8, 5, 6))
    assert [(round(y * 5 - 0.5), round(x * 6 - 0.5)) for x, y in reference[0].tolist()][3] == (1, 2)
    assert pos.shape == (2, 3, 8)


def test_after_training_the_selected_queries_start_on_the_objects():
    torch.manual_seed(0)
    decoder = InstanceMasksDecoder(embed_dim=32, num_queries=10, num_classes=3, frames=1, layers=2, heads=4,
                                   points=2, ffn_dim=64, dropout=0.0, bev_hw=(H, W), bev_range=RANGE,
                                   query_selection=True)  # fmt: skip
    criterion = SetCriterion(num_classes=3, matcher=FutureInstanceMatcher(), bev_range=RANGE)
    f0, target = crafted_scene(32)
    optimizer = torch.optim.AdamW(decoder.parameters(), lr=2e-3)
    for _ in range(60):
        terms = criterion(decoder(f0), [target])
        optimizer.zero_grad()
        weighted_sum(terms, LossConfig()).backward()
        optimizer.step()
    assert "loss_objectness" in terms
    assert decoder.selection is not None
    with torch.no_grad():
        _, reference, _ = decoder.selection(f0[:, 0] + decoder.bev_pos, decoder.bev_pos)
    first = {(round(y * H - 0.5), round(x * W - 0.5)) for x, y in reference[0, : len(BLOBS)].tolist()}
    assert first == set(BLOBS)
