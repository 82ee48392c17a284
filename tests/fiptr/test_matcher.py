"""`FutureInstanceMatcher` alone: its costs against a per-pair loop, its assignment against brute force."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from fiptr.config import MatcherConfig
from fiptr.model.box_coder import MATCH_DIMS
from fiptr.model.matcher import FutureInstanceMatcher, build_matcher

MODES = ("multi", "single", "none")
K, T, H, W = 3, 3, 4, 5


def random_outputs(gen: torch.Generator, B: int, Q: int) -> dict[str, torch.Tensor]:
    return {
        "pred_logits": torch.randn(B, Q, K, generator=gen) * 2,
        "pred_boxes": torch.rand(B, Q, 10, generator=gen),
        "pred_masks": torch.randn(B, Q, T, H, W, generator=gen) * 3,
    }


def random_target(gen: torch.Generator, G: int) -> dict[str, torch.Tensor]:
    return {
        "labels": torch.randint(0, K, (G,), generator=gen),
        "boxes": torch.rand(G, 10, generator=gen),
        "masks": torch.rand(G, T, H, W, generator=gen) > 0.6,
    }


def naive_cost(outputs: dict[str, torch.Tensor], target: dict[str, torch.Tensor], b: int, mode: str) -> torch.Tensor:
    """The matching cost written out one (query, target, frame) at a time with scalars."""
    alpha, gamma, eps = 0.25, 2.0, 1e-3
    Q, G = outputs["pred_logits"].shape[1], len(target["labels"])
    cost = torch.zeros(Q, G, dtype=torch.float64)
    frames = {"multi": range(T), "single": range(1), "none": range(0)}[mode]
    for q in range(Q):
        for g in range(G):
            p = torch.sigmoid(outputs["pred_logits"][b, q, target["labels"][g]]).item()
            focal = -math.log(p + 1e-12) * alpha * (1 - p) ** gamma + math.log(1 - p + 1e-12) * (1 - alpha) * p**gamma
            l1 = sum(
                abs(outputs["pred_boxes"][b, q, d].item() - target["boxes"][g, d].item()) for d in range(MATCH_DIMS)
            )
            dice = 0.0
            for t in frames:
                pm = torch.sigmoid(outputs["pred_masks"][b, q, t]).double()
                gm = target["masks"][g, t].double()
                dice += 1 - (2 * (pm * gm).sum().item() + eps) / (pm.sum().item() + gm.sum().item() + eps)
            cost[q, g] = 2.0 * focal + 0.25 * l1 + 1.0 * dice
    return cost


def brute_force_min(cost: torch.Tensor) -> float:
    """Least total cost over every injection of the smaller side into the larger."""
    Q, G = cost.shape
    if Q >= G:
        return min(sum(cost[p[g], g].item() for g in range(G)) for p in itertools.permutations(range(Q), G))
    return min(sum(cost[q, p[q]].item() for q in range(Q)) for p in itertools.permutations(range(G), Q))


def assigned_cost(cost: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor) -> float:
    return cost[rows, cols].sum().item()


@pytest.mark.parametrize("mode", MODES)
def test_cost_matrix_equals_per_pair_loop(mode):
    gen = torch.Generator().manual_seed(0)
    outputs = random_outputs(gen, B=2, Q=4)
    targets = [random_target(gen, 3), random_target(gen, 2)]
    costs = FutureInstanceMatcher(mode=mode).cost_matrices(outputs, targets)
    for b, target in enumerate(targets):
        torch.testing.assert_close(costs[b].double(), naive_cost(outputs, target, b, mode), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("mode", MODES)
def test_assignment_is_optimal_against_brute_force(mode):
    gen = torch.Generator().manual_seed(1)
    matcher = FutureInstanceMatcher(mode=mode)
    for Q, G in [(1, 1), (3, 2), (4, 4), (5, 3), (5, 4), (2, 4), (3, 4)]:
        outputs = random_outputs(gen, B=1, Q=Q)
        target = random_target(gen, G)
        ((rows, cols),) = matcher(outputs, [target])
        assert len(rows) == len(cols) == min(Q, G)
        assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)  # one-to-one
        cost = naive_cost(outputs, target, 0, mode)
        assert assigned_cost(cost, rows, cols) == pytest.approx(brute_force_min(cost), abs=1e-5)


def test_empty_targets_give_empty_indices():
    gen = torch.Generator().manual_seed(2)
    outputs = random_outputs(gen, B=2, Q=4)
    for mode in MODES:
        indices = FutureInstanceMatcher(mode=mode)(outputs, [random_target(gen, 0), random_target(gen, 2)])
        rows, cols = indices[0]
        assert rows.dtype == cols.dtype == torch.int64 and rows.numel() == cols.numel() == 0
        assert len(indices[1][0]) == 2


def test_more_targets_than_queries_matches_every_query():
    gen = torch.Generator().manual_seed(3)
    ((rows, cols),) = FutureInstanceMatcher()(random_outputs(gen, B=1, Q=2), [random_target(gen, 4)])
    assert rows.tolist() == [0, 1] and len(set(cols.tolist())) == 2 and cols.max() < 4


@pytest.mark.parametrize("mode", MODES)
def test_permuting_predictions_permutes_the_assignment(mode):
    gen = torch.Generator().manual_seed(4)
    Q = 6
    outputs = random_outputs(gen, B=1, Q=Q)
    target = random_target(gen, 4)
    perm = torch.randperm(Q, generator=gen)  # new query i is old query perm[i]
    permuted = {k: v[:, perm] for k, v in outputs.items()}
    matcher = FutureInstanceMatcher(mode=mode)
    ((rows, cols),) = matcher(outputs, [target])
    ((prow, pcol),) = matcher(permuted, [target])
    old = dict(zip(cols.tolist(), rows.tolist()))  # target -> query
    new = {g: perm[q].item() for g, q in zip(pcol.tolist(), prow.tolist())}
    assert old == new


def crossing_masks() -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """Two identical-looking queries; at t = 0 query 0 fits target 0, at t >= 1 it fits target 1."""
    left = torch.zeros(H, W)
    left[:, :2] = 1
    right = 1 - left
    tgt_masks = torch.stack([left.expand(T, H, W), right.expand(T, H, W)])  # (2, T, H, W)
    logit = lambda m: (m * 2 - 1) * 10  # noqa: E731
    q0 = torch.stack([logit(left)] + [logit(right)] * (T - 1))
    q1 = torch.stack([logit(right)] + [logit(left)] * (T - 1))
    outputs = {
        "pred_logits": torch.zeros(1, 2, K),
        "pred_boxes": torch.full((1, 2, 10), 0.5),
        "pred_masks": torch.stack([q0, q1])[None],  # (1, 2, T, H, W)
    }
    target = {"labels": torch.tensor([0, 0]), "boxes": torch.full((2, 10), 0.5), "masks": tgt_masks.bool()}
    return outputs, target


def test_single_uses_only_the_present_frame_and_multi_uses_all():
    outputs, target = crossing_masks()
    ((_, single),) = FutureInstanceMatcher(mode="single")(outputs, [target])
    ((_, multi),) = FutureInstanceMatcher(mode="multi")(outputs, [target])
    assert single.tolist() == [0, 1]  # frame 0 alone
    assert multi.tolist() == [1, 0]  # the two later frames outvote frame 0

    gen = torch.Generator().manual_seed(5)
    for _ in range(3):  # whatever the later frames hold, "single" does not move
        changed = dict(outputs)
        changed["pred_masks"] = outputs["pred_masks"].clone()
        changed["pred_masks"][:, :, 1:] = torch.randn(1, 2, T - 1, H, W, generator=gen) * 10
        ((_, cols),) = FutureInstanceMatcher(mode="single")(changed, [target])
        assert cols.tolist() == [0, 1]


def test_none_mode_needs_no_masks():
    gen = torch.Generator().manual_seed(6)
    outputs = random_outputs(gen, B=1, Q=3)
    del outputs["pred_masks"]
    target = random_target(gen, 2)
    del target["masks"]
    ((rows, _),) = FutureInstanceMatcher(mode="none")(outputs, [target])
    assert len(rows) == 2


def test_matching_is_independent_of_gradients_and_config_builds():
    gen = torch.Generator().manual_seed(7)
    outputs = {k: v.requires_grad_() for k, v in random_outputs(gen, B=1, Q=3).items()}
    costs = FutureInstanceMatcher().cost_matrices(outputs, [random_target(gen, 2)])
    assert not costs[0].requires_grad
    matcher = build_matcher(MatcherConfig(mode="single", cost_class=1.0))
    assert matcher.mode == "single" and matcher.cost_class == 1.0
    with pytest.raises(ValueError):
        FutureInstanceMatcher(mode="every")


def test_non_finite_predictions_are_reported():
    gen = torch.Generator().manual_seed(8)
    outputs = random_outputs(gen, B=1, Q=3)
    outputs["pred_boxes"][0, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="not finite"):
        FutureInstanceMatcher()(outputs, [random_target(gen, 2)])
