"""Deformable attention and FADA against a naive loop reference, the cell convention, and the flow's only path."""

from __future__ import annotations

import math

import pytest
import torch
from torch import Tensor

from fiptr.model.attention import DeformableAttention, FlowAwareDeformableAttention

C, HEADS, POINTS = 8, 2, 3
H, W = 4, 6  # not square, so a swapped x / y shows


def deformable_attention_reference(
    attn: DeformableAttention, query: Tensor, reference_points: Tensor, value: Tensor, offset_extra: Tensor | None
) -> Tensor:
    """Loop over batch, query, head and point, with hand-written bilinear interpolation and zero padding."""
    B, L, _ = query.shape
    _, _, Hv, Wv = value.shape
    d = C // HEADS
    v = torch.einsum("oc,bchw->bohw", attn.value_proj.weight, value) + attn.value_proj.bias[:, None, None]
    offset_in = query if offset_extra is None else torch.cat([offset_extra, query], dim=-1)
    offsets = attn.sampling_offsets(offset_in).view(B, L, HEADS, POINTS, 2)
    weights = attn.attention_weights(query).view(B, L, HEADS, POINTS).softmax(-1)

    def pixel(b: int, m: int, row: int, col: int) -> Tensor:
        if 0 <= row < Hv and 0 <= col < Wv:
            return v[b, m * d : (m + 1) * d, row, col]
        return torch.zeros(d, dtype=v.dtype)

    out = torch.zeros(B, L, C, dtype=v.dtype)
    for b in range(B):
        for q in range(L):
            for m in range(HEADS):
                acc = torch.zeros(d, dtype=v.dtype)
                for k in range(POINTS):
                    # Normalised location -> continuous pixel coordinates, in which cell centres are integers.
                    x = (reference_points[b, q, 0] * Wv + offsets[b, q, m, k, 0] - 0.5).item()
                    y = (reference_points[b, q, 1] * Hv + offsets[b, q, m, k, 1] - 0.5).item()
                    x0, y0 = math.floor(x), math.floor(y)
                    fx, fy = x - x0, y - y0
                    sample = (
                        pixel(b, m, y0, x0) * (1 - fx) * (1 - fy)
                        + pixel(b, m, y0, x0 + 1) * fx * (1 - fy)
                        + pixel(b, m, y0 + 1, x0) * (1 - fx) * fy
                        + pixel(b, m, y0 + 1, x0 + 1) * fx * fy
                    )
                    acc = acc + weights[b, q, m, k] * sample
                out[b, q, m * d : (m + 1) * d] = acc
    return attn.output_proj(out)


def randomise(module: torch.nn.Module, generator: torch.Generator, scale: float = 1.0) -> None:
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=generator, dtype=p.dtype) * scale)


def inputs(generator: torch.Generator, B: int = 2, L: int = 5) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    query = torch.randn(B, L, C, generator=generator, dtype=torch.float64)
    reference_points = torch.rand(B, L, 2, generator=generator, dtype=torch.float64)
    value = torch.randn(B, C, H, W, generator=generator, dtype=torch.float64)
    flow = 2 * torch.randn(B, L, 2, generator=generator, dtype=torch.float64)
    return query, reference_points, value, flow


@pytest.mark.parametrize("with_flow", [False, True])
def test_matches_naive_reference_including_samples_off_the_map(with_flow: bool) -> None:
    g = torch.Generator().manual_seed(0)
    cls = FlowAwareDeformableAttention if with_flow else DeformableAttention
    attn = cls(embed_dim=C, heads=HEADS, points=POINTS).double()
    randomise(attn, g)
    with torch.no_grad():  # offsets of several cells, so that many samples fall partly or wholly off the 4 x 6 map
        attn.sampling_offsets.bias.mul_(3.0)
    query, ref, value, flow = inputs(g)
    extra = flow if with_flow else None

    offset_in = query if extra is None else torch.cat([extra, query], dim=-1)
    offsets = attn.sampling_offsets(offset_in).view(2, 5, HEADS, POINTS, 2)
    x = ref[:, :, None, None, 0] * W + offsets[..., 0]
    y = ref[:, :, None, None, 1] * H + offsets[..., 1]
    outside = (x < 0) | (x > W) | (y < 0) | (y > H)
    assert 0 < outside.float().mean() < 1, "the case must mix samples on and off the map"

    got = attn(query, ref, value, flow) if with_flow else attn(query, ref, value)
    torch.testing.assert_close(got, deformable_attention_reference(attn, query, ref, value, extra))


def test_zero_offset_reads_the_reference_cell_and_x_is_the_column() -> None:
    attn = DeformableAttention(embed_dim=C, heads=HEADS, points=POINTS).double()
    with torch.no_grad():
        for proj in (attn.value_proj, attn.output_proj):
            proj.weight.copy_(torch.eye(C))
        attn.sampling_offsets.bias.zero_()
    value = torch.randn(1, C, H, W, dtype=torch.float64)
    i, j = 1, 2
    centre = torch.tensor([[[(j + 0.5) / W, (i + 0.5) / H]]], dtype=torch.float64)  # (1, 1, 2)
    query = torch.randn(1, 1, C, dtype=torch.float64)
    torch.testing.assert_close(attn(query, centre, value)[0, 0], value[0, :, i, j])

    with torch.no_grad():  # every point one cell along +x: the next column, same row
        attn.sampling_offsets.bias.view(HEADS, POINTS, 2)[..., 0] = 1.0
    torch.testing.assert_close(attn(query, centre, value)[0, 0], value[0, :, i, j + 1])


def test_init_is_deformable_detr() -> None:
    attn = FlowAwareDeformableAttention(embed_dim=C, heads=4, points=POINTS)
    assert torch.count_nonzero(attn.sampling_offsets.weight) == 0
    assert torch.count_nonzero(attn.attention_weights.weight) == 0
    assert torch.count_nonzero(attn.attention_weights.bias) == 0
    bias = attn.sampling_offsets.bias.view(4, POINTS, 2)
    # Head m points along angle 2πm/4 (scaled onto the unit square); point k sits k + 1 cells away.
    directions = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    expected = directions[:, None, :] * torch.arange(1.0, POINTS + 1)[None, :, None]
    torch.testing.assert_close(bias, expected, atol=1e-6, rtol=0)


def test_fada_with_zero_flow_columns_is_vanilla_attention_for_any_flow() -> None:
    g = torch.Generator().manual_seed(1)
    fada = FlowAwareDeformableAttention(embed_dim=C, heads=HEADS, points=POINTS).double()
    randomise(fada, g)
    vanilla = DeformableAttention(embed_dim=C, heads=HEADS, points=POINTS).double()
    with torch.no_grad():
        fada.sampling_offsets.weight[:, :2] = 0.0  # the flow columns come first, as in concat(flow, Q)
        state = fada.state_dict()
        state["sampling_offsets.weight"] = state["sampling_offsets.weight"][:, 2:]
        vanilla.load_state_dict(state)
    query, ref, value, flow = inputs(g)
    expected = vanilla(query, ref, value)
    for f in (flow, 10 * flow, torch.zeros_like(flow)):
        torch.testing.assert_close(fada(query, ref, value, f), expected)


def test_fada_output_follows_the_flow_once_its_columns_are_non_zero() -> None:
    g = torch.Generator().manual_seed(2)
    fada = FlowAwareDeformableAttention(embed_dim=C, heads=HEADS, points=POINTS).double()
    randomise(fada, g)
    query, ref, value, flow = inputs(g)
    a = fada(query, ref, value, flow)
    b = fada(query, ref, value, flow + 0.7)
    assert (a - b).abs().max() > 1e-3


def test_shapes_and_reference_points_broadcast_over_the_batch() -> None:
    attn = DeformableAttention(embed_dim=16, heads=4, points=2)
    query, value = torch.randn(3, 7, 16), torch.randn(3, 16, 5, 9)
    ref = torch.rand(1, 7, 2)
    out = attn(query, ref, value)
    assert out.shape == (3, 7, 16)
    torch.testing.assert_close(out, attn(query, ref.expand(3, 7, 2), value))

    fada = FlowAwareDeformableAttention(embed_dim=16, heads=4, points=2)
    assert fada(query, ref, value, torch.randn(3, 7, 2)).shape == (3, 7, 16)


def test_extra_offset_input_is_required_exactly_when_declared() -> None:
    query, ref, value = torch.randn(1, 3, C), torch.rand(1, 3, 2), torch.randn(1, C, H, W)
    with pytest.raises(ValueError):
        DeformableAttention(embed_dim=C, heads=HEADS, points=POINTS)(query, ref, value, torch.randn(1, 3, 2))
    with pytest.raises(ValueError):
        DeformableAttention(embed_dim=C, heads=HEADS, points=POINTS, offset_extra_dim=2)(query, ref, value)


def test_gradients_reach_query_value_and_flow() -> None:
    g = torch.Generator().manual_seed(3)
    fada = FlowAwareDeformableAttention(embed_dim=C, heads=HEADS, points=POINTS).double()
    randomise(fada, g, scale=0.5)
    query, ref, value, flow = (x.requires_grad_() for x in inputs(g))
    fada(query, ref, value, flow).square().sum().backward()
    for name, x in (("query", query), ("value", value), ("flow", flow)):
        assert x.grad is not None and x.grad.abs().sum() > 0, name
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in fada.parameters())


def test_bf16_autocast_runs_and_stays_close_to_fp32() -> None:
    g = torch.Generator().manual_seed(4)
    fada = FlowAwareDeformableAttention(embed_dim=16, heads=4, points=2)
    query, ref, value = torch.randn(2, 6, 16, generator=g), torch.rand(2, 6, 2, generator=g), torch.randn(2, 16, 4, 5)
    flow = torch.randn(2, 6, 2, generator=g)
    expected = fada(query, ref, value, flow)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = fada(query, ref, value, flow)
    torch.testing.assert_close(got.float(), expected, atol=0.1, rtol=0.05)
