"""The flow-aware BEV predictor: shapes, F_0 passed through, per-step parts, the use_flow switch, gradients, overfit."""

from __future__ import annotations

import torch

from fiptr.model.attention import DeformableAttention, FlowAwareDeformableAttention
from fiptr.model.predictor import FlowAwareBEVPredictor, FlowCNN, FuturePredictorLayer

C, H, W, T_OUT, LAYERS = 16, 5, 6, 3, 2


def make(**overrides: object) -> FlowAwareBEVPredictor:
    kwargs: dict = dict(
        embed_dim=C, bev_hw=(H, W), future_frames=T_OUT, layers=LAYERS, heads=4, points=2, ffn_dim=32, dropout=0.0
    )
    kwargs.update(overrides)
    torch.manual_seed(0)
    return FlowAwareBEVPredictor(**kwargs)


def f0(B: int = 2, seed: int = 0) -> torch.Tensor:
    return torch.randn(B, C, H, W, generator=torch.Generator().manual_seed(seed))


def perturb_flow_cnns(model: FlowAwareBEVPredictor, shift: float) -> None:
    """Shift every predicted flow by `shift` cells in x (the bias of the last block's shortcut)."""
    with torch.no_grad():
        for cnn in model.flow_cnns:
            assert isinstance(cnn, FlowCNN) and cnn.block2.shortcut.bias is not None
            cnn.block2.shortcut.bias[0] += shift


def test_output_shapes_for_a_batch_of_two() -> None:
    out = make()(f0(B=2))
    assert set(out) == {"features", "flow"}
    assert out["features"].shape == (2, T_OUT + 1, C, H, W)
    assert out["flow"].shape == (2, T_OUT, 2, H, W)


def test_f0_is_passed_through_unchanged() -> None:
    x = f0()
    assert torch.equal(make()(x)["features"][:, 0], x)


def test_samples_of_a_batch_do_not_interact() -> None:
    model = make().eval()  # BatchNorm in eval mode: the only batch-coupled part
    x = f0(B=3)
    together = model(x)
    alone = model(x[1:2])
    torch.testing.assert_close(together["features"][1:2], alone["features"])
    torch.testing.assert_close(together["flow"][1:2], alone["flow"])


def test_reference_grid_is_the_cell_centres_and_not_saved() -> None:
    model = make()
    ref = model.reference_points.view(H, W, 2)
    torch.testing.assert_close(ref[2, 3], torch.tensor([(3 + 0.5) / W, (2 + 0.5) / H]))
    assert "reference_points" not in model.state_dict()


def test_positional_encoding_is_column_then_row() -> None:
    model = make()
    pos = model.positional_encoding().view(H, W, C)
    torch.testing.assert_close(pos[2, 3, : C // 2], model.col_embed[3])
    torch.testing.assert_close(pos[2, 3, C // 2 :], model.row_embed[2])


def test_each_step_has_its_own_flow_cnn_and_layers() -> None:
    model = make()
    cnns = [model.flow_cnn(t) for t in range(1, T_OUT + 1)]
    layers = [layer for t in range(1, T_OUT + 1) for layer in model.step_layers(t)]
    assert len({id(m) for m in cnns}) == T_OUT
    assert len({id(m) for m in layers}) == T_OUT * LAYERS
    pointers = [p.data_ptr() for m in cnns + layers for p in m.parameters()]
    assert len(pointers) == len(set(pointers)), "no parameter may be shared across steps or depths"
    assert all(isinstance(layer.attn, FlowAwareDeformableAttention) for layer in layers)


def test_share_flow_cnn_uses_one_flow_cnn_for_every_step() -> None:
    shared, separate = make(share_flow_cnn=True), make()
    assert all(shared.flow_cnn(t) is shared.flow_cnn(1) for t in range(2, T_OUT + 1))
    per_cnn = sum(p.numel() for p in separate.flow_cnn(1).parameters())
    n_shared = sum(p.numel() for p in shared.parameters())
    n_separate = sum(p.numel() for p in separate.parameters())
    assert n_separate - n_shared == (T_OUT - 1) * per_cnn
    layers = [layer for t in range(1, T_OUT + 1) for layer in shared.step_layers(t)]
    assert len({id(m) for m in layers}) == T_OUT * LAYERS  # the layers stay per step


def test_use_flow_false_ignores_the_flow_but_still_predicts_it() -> None:
    model = make(use_flow=False).eval()
    assert all(type(layer.attn) is DeformableAttention for layer in model.layers)
    x = f0()
    before = model(x)
    perturb_flow_cnns(model, 3.0)
    after = model(x)
    torch.testing.assert_close(after["flow"][:, :, 0], before["flow"][:, :, 0] + 3.0)
    torch.testing.assert_close(after["features"], before["features"], rtol=0, atol=0)


def test_use_flow_true_follows_the_flow_once_offsets_see_it() -> None:
    model = make(use_flow=True).eval()
    with torch.no_grad():  # Deformable DETR's init zeroes the flow columns; give them weight, as training would
        for layer in model.layers:
            assert isinstance(layer, FuturePredictorLayer)
            layer.attn.sampling_offsets.weight[:, :2].normal_(0.0, 0.5)
    x = f0()
    before = model(x)
    perturb_flow_cnns(model, 3.0)
    after = model(x)
    torch.testing.assert_close(after["features"][:, 0], before["features"][:, 0])
    for t in range(1, T_OUT + 1):
        assert (after["features"][:, t] - before["features"][:, t]).abs().max() > 1e-3, f"F_{t} ignores the flow"


def test_every_parameter_gets_a_gradient_from_features_and_flow() -> None:
    model = make(dropout=0.1).train()
    out = model(f0())
    target_flow = torch.randn_like(out["flow"])
    loss = out["features"][:, 1:].square().mean() + torch.nn.functional.smooth_l1_loss(out["flow"], target_flow)
    loss.backward()
    missing = [n for n, p in model.named_parameters() if p.grad is None or p.grad.abs().sum() == 0]
    assert not missing, f"no gradient: {missing}"


def test_a_few_adam_steps_fit_a_target_future() -> None:
    model = make().train()
    x = f0(B=2)
    target = torch.randn(2, T_OUT, C, H, W, generator=torch.Generator().manual_seed(5))
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-2)
    losses = []
    for _ in range(15):
        loss = (model(x)["features"][:, 1:] - target).square().mean()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    # against predicting zeros (what a LayerNorm output with its gain shrunk to 0 gives), not the first loss
    assert losses[-1] < 0.5 * target.square().mean().item(), losses
