"""The BEVFormer-style encoder: pillar projection by hand, masking, spatial cross-attention against a hand-worked
average, the frame-to-frame alignment, which camera a cell of the present BEV reads, and a tiny model that learns
with it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from fiptr.model.encoder import BEVFormerEncoder, SpatialCrossAttention, build_encoder, project_to_cameras
from fiptr.model.encoder.bevformer import pillar_points, previous_to_current
from fiptr.model.encoder.temporal import warp_to_present
from simdata.config import DATA_PRESETS
from simdata.geometry import BEVGrid, pose_matrix
from tests.fiptr.test_encoder import TINY, TINY_GRID, TINY_HW, camera_batch

F_PX, CX, CY, H_PX, W_PX = 100.0, 64.0, 24.0, 48, 128


def front_camera() -> tuple[torch.Tensor, torch.Tensor]:
    """K and cam2ego of one camera at ego (1, 0, 1.5) looking along +x (camera x = -ego y, camera y = -ego z)."""
    K = torch.tensor([[F_PX, 0, CX], [0, F_PX, CY], [0, 0, 1.0]])
    cam2ego = torch.eye(4)
    cam2ego[:3, :3] = torch.tensor([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])  # columns: camera x, y, z in ego axes
    cam2ego[:3, 3] = torch.tensor([1.0, 0.0, 1.5])
    return K[None, None], cam2ego[None, None]


def test_pillar_points_are_cell_centres_at_each_height():
    grid = BEVGrid(-2.0, 2.0, -1.0, 1.0, 1.0)  # 2 rows x 4 columns
    pts = pillar_points(grid, (0.5, 2.0))
    assert pts.shape == (8, 2, 3)
    assert pts[0, 0].tolist() == [-1.5, -0.5, 0.5] and pts[5, 1].tolist() == [-0.5, 0.5, 2.0]  # row 1, column 1


def test_projection_matches_hand_computed_pixels_and_masks_points_behind_or_outside():
    K, cam2ego = front_camera()
    points = torch.tensor([[[10.0, 2.0, 1.5], [10.0, 0.0, 0.5]], [[-10.0, 0.0, 1.5], [3.0, 30.0, 1.5]]])
    uv, visible = project_to_cameras(points, K, cam2ego, (H_PX, W_PX))
    # (10, 2, 1.5): camera (x, y, z) = (-2, 0, 9) -> u = 100 * -2 / 9 + 64, v = 24
    assert uv[0, 0, 0, 0].tolist() == pytest.approx([(64 - 200 / 9) / W_PX, 24 / H_PX])
    # (10, 0, 0.5): camera (0, 1, 9) -> u = 64, v = 24 + 100 / 9 (below the horizon, a point to the left is left)
    assert uv[0, 0, 0, 1].tolist() == pytest.approx([64 / W_PX, (24 + 100 / 9) / H_PX])
    assert visible[0, 0, 0].tolist() == [True, True]
    assert visible[0, 0, 1].tolist() == [False, False]  # behind the camera; and 30 m to the left at 2 m ahead


def test_spatial_cross_attention_averages_the_cameras_that_see_the_pillar_and_ignores_unseen_queries():
    torch.manual_seed(0)
    C, N, L = 8, 3, 4
    sca = SpatialCrossAttention(embed_dim=C, heads=1, points=1, heights=2)
    with torch.no_grad():
        sca.sampling_offsets.bias.zero_()  # sample exactly at the projections
    # camera n's features are one constant vector c_n everywhere, so a sample reads value_proj(c_n)
    consts = torch.randn(N, C)
    feats = consts[None, :, :, None, None].expand(1, N, C, 3, 5).contiguous()
    uv = torch.rand(1, N, L, 2, 2) * 0.6 + 0.2  # between the outer feature-pixel centres: no zero padding read
    visible = torch.zeros(1, N, L, 2, dtype=torch.bool)
    visible[0, 0, 0] = True  # query 0: cameras 0 and 2 see it (camera 2 only its upper point)
    visible[0, 2, 0, 1] = True
    visible[0, 1, 1] = True  # query 1: camera 1 only; queries 2, 3: no camera
    query = torch.randn(1, L, C)
    out = sca(query, feats, uv, visible)
    values = sca.value_proj(consts)  # (N, C)
    # query 0: camera 0 gives value_0 (both points seen, weights 1/2 + 1/2); camera 2 gives value_2 / 2 (one of
    # the two equally weighted points); averaged over the 2 cameras
    expected0 = sca.output_proj((values[0] + values[2] / 2) / 2)
    assert out[0, 0].tolist() == pytest.approx(expected0.tolist(), abs=1e-5)
    assert out[0, 1].tolist() == pytest.approx(sca.output_proj(values[1]).tolist(), abs=1e-5)
    for q in (2, 3):  # no camera sees the pillar: nothing from the images
        assert out[0, q].tolist() == pytest.approx(sca.output_proj.bias.tolist(), abs=1e-6)
    other = sca(query, torch.randn_like(feats), uv, visible)
    assert torch.allclose(other[0, 2:], out[0, 2:]) and not torch.allclose(other[0, :2], out[0, :2])


def naive_sca(sca: SpatialCrossAttention, query, feats, uv, visible):
    """Every camera samples for every query (the per-camera gathering left out)."""
    B, L, C = query.shape
    N, fh, fw = feats.shape[1], feats.shape[-2], feats.shape[-1]
    M, Z, K = sca.heads, sca.heights, sca.points
    offsets = sca.sampling_offsets(query).view(B, L, M, Z, K, 2) / torch.tensor([fw, fh])
    weights = sca.attention_weights(query).view(B, L, M, Z * K).softmax(-1).view(B, L, M, Z, K)
    values = sca.value_proj(feats.flatten(3).transpose(2, 3)).transpose(2, 3).reshape(B, N, M, C // M, fh, fw)
    out = torch.zeros(B, L, C)
    for b in range(B):
        for q in range(L):
            cams = [n for n in range(N) if visible[b, n, q].any()]
            for n in cams:
                for m in range(M):
                    loc = uv[b, n, q][:, None, :] + offsets[b, q, m]  # (Z, K, 2)
                    s = torch.nn.functional.grid_sample(values[b, n, m][None], (2 * loc - 1)[None],
                                                        align_corners=False)[0]  # (C/M, Z, K)  # fmt: skip
                    w = weights[b, q, m] * visible[b, n, q][:, None]
                    out[b, q, m * (C // M) : (m + 1) * (C // M)] += (s * w).sum((1, 2)) / len(cams)
    return sca.output_proj(out)


def test_spatial_cross_attention_matches_a_naive_loop_over_cameras_and_queries():
    torch.manual_seed(1)
    B, C, N, L = 2, 8, 4, 12
    sca = SpatialCrossAttention(embed_dim=C, heads=2, points=2, heights=3)
    torch.nn.init.normal_(sca.sampling_offsets.weight, std=0.3)
    torch.nn.init.normal_(sca.attention_weights.weight, std=0.3)
    query, feats = torch.randn(B, L, C), torch.randn(B, N, C, 5, 7)
    uv = torch.rand(B, N, L, 3, 2) * 1.2 - 0.1
    visible = torch.rand(B, N, L, 3) < 0.3  # cameras see different numbers of queries; some queries none
    with torch.no_grad():
        assert torch.allclose(sca(query, feats, uv, visible), naive_sca(sca, query, feats, uv, visible), atol=1e-5)


def test_previous_frame_is_aligned_into_the_current_one():
    grid = BEVGrid(-20.0, 20.0, -20.0, 20.0, 1.0)
    # poses in the present frame: frame t-1 at x = -5, frame t at x = -2 (the ego drove 3 m along +x)
    motion = torch.stack([torch.tensor(pose_matrix(-5.0, 0.0, 0.0)), torch.tensor(pose_matrix(-2.0, 0.0, 0.0))])
    step = previous_to_current(motion[None].float(), 1)
    bev = torch.zeros(1, 1, 1, grid.H, grid.W)
    bev[..., 20, 30] = 1.0  # frame t-1: a blob at cell (row 20, col 30), x = 10.5 m
    out = warp_to_present(bev, step[:, None], grid)[0, 0, 0]
    assert out.argmax().item() == 20 * grid.W + 27  # 3 m closer in frame t: x = 7.5 m, column 27


def bevformer_config():
    enc = dataclasses.replace(TINY.encoder, kind="bevformer", bevformer_layers=1)
    return dataclasses.replace(TINY, encoder=enc)


def test_bevformer_encoder_shapes_and_gradients():
    enc = build_encoder(bevformer_config(), TINY_GRID, TINY_HW, past_frames=3)
    assert isinstance(enc, BEVFormerEncoder)
    out = enc(camera_batch())
    assert out["bev"].shape == (2, TINY.embed_dim, 80, 80) and torch.isfinite(out["bev"]).all()
    out["bev"].square().mean().backward()
    # bev_pos reaches F0 only through the sampling offsets and attention weights, zero-initialised as in
    # Deformable DETR, so its first gradient is zero by design; every other parameter's must not be
    dead = [n for n, p in enc.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert dead == ["bev_pos"], dead


@pytest.mark.parametrize(("x_m", "seen_by"), [(30.0, "CAM_FRONT"), (-30.0, "CAM_BACK")])
def test_a_cell_of_the_present_bev_reads_only_the_present_images_of_the_camera_that_sees_it(x_m, seen_by):
    from simdata.cameras import CAMERA_NAMES

    # on the ego's axis 30 m ahead (behind) only CAM_FRONT (CAM_BACK) looks: the others' fields of view (65
    # degrees, 90 at the back, yawed by 55 and 110) leave the axis out; past frames train no gradient by design.
    # eval(): in training the backbone's batch norm couples all the images of a batch
    enc = build_encoder(bevformer_config(), TINY_GRID, TINY_HW, past_frames=3).eval()
    batch = camera_batch()
    batch["images"].requires_grad_(True)
    col, row = np.rint(TINY_GRID.ego_to_cell(np.array([x_m, 0.0]))).astype(int)
    # a random readout: F0's channels end in a LayerNorm, whose plain sum over channels has no gradient at all
    readout = torch.randn(TINY.embed_dim, generator=torch.Generator().manual_seed(0))
    (enc(batch)["bev"][0, :, row, col] @ readout).backward()
    assert batch["images"].grad is not None
    grad = batch["images"].grad.abs().sum(dim=(3, 4, 5))  # [B, T, N]
    reads = [name for name, g in zip(CAMERA_NAMES, grad[0, -1]) if g > 0]
    assert reads == [seen_by], reads
    assert grad[0, :-1].sum() == 0 and grad[1].sum() == 0


# The loss falls as fast with blank images (the decoder's queries memorise two samples in 10 steps): that the
# encoder reads the images, and where, is the test above's to show.
def test_a_tiny_fipTR_with_the_bevformer_encoder_lowers_its_loss(tmp_path):
    from fiptr.model.fiptr import build_fiptr, build_targets
    from fiptr.model.losses import build_set_criterion, weighted_sum
    from simdata.config import CLASSES
    from simdata.dataset import SimBEVDataset, collate
    from simdata.generate import generate_dataset

    data_cfg = dataclasses.replace(DATA_PRESETS["tiny"], episodes=3)
    generate_dataset(data_cfg, tmp_path / "ds", progress=False)
    ds = SimBEVDataset(tmp_path / "ds", "train")
    torch.manual_seed(0)
    cfg = bevformer_config()
    model = build_fiptr(cfg, ds.config)
    criterion = build_set_criterion(cfg.matcher, cfg.loss, num_classes=len(CLASSES))
    batch = collate([ds[i] for i in range(2)])
    optimizer = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(10):
        out = model(batch)
        terms = criterion(out, build_targets(batch), flow=batch["flow"][:, 1:],
                          flow_mask=batch["flow_mask"][:, 1:])  # fmt: skip
        total = weighted_sum(terms, cfg.loss)
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        losses.append(total.item())
    assert min(losses[-3:]) < 0.6 * losses[0], losses
