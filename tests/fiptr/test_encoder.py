"""Temporal BEV encoder: LSS splatting and frustum geometry, the ego-motion warp, depth loss, shapes, gradients."""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import TypedDict

import numpy as np
import pytest
import torch

from fiptr.config import RUN_PRESETS
from fiptr.model.encoder import CameraBEVEncoder, OracleBEVEncoder, build_encoder, depth_loss, depth_targets
from fiptr.model.encoder.lss import IGNORE, LSSViewTransformer, bev_cell_index, frustum_to_ego
from fiptr.model.encoder.temporal import warp_to_present
from simdata.cameras import build_rig, camera_rotation
from simdata.config import DATA_PRESETS
from simdata.geometry import BEVGrid, pose_matrix

TINY = RUN_PRESETS["tiny"].model
TINY_GRID = BEVGrid.from_config(DATA_PRESETS["tiny"].grid)  # 80 x 80 at 1.25 m
TINY_HW = (DATA_PRESETS["tiny"].camera.height_px, DATA_PRESETS["tiny"].camera.width_px)  # 48 x 128


class DepthRange(TypedDict):
    """depth_loss's depth-bin keyword arguments, so `**kw` type-checks against its signature."""

    depth_min_m: float
    depth_max_m: float


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def naive_lss(prob, context, K, cam2ego, grid, image_hw, depths, z_range):
    """Per-point Python accumulation in float64: prob [M, N, D, fh, fw], context [M, N, C, fh, fw]."""
    M, N, D, fh, fw = prob.shape
    C = context.shape[2]
    h, w = image_hw
    out = np.zeros((M, C, grid.H, grid.W))
    kept = 0
    for m, n, k, i, j in itertools.product(range(M), range(N), range(D), range(fh), range(fw)):
        u, v = (j + 0.5) * w / fw, (i + 0.5) * h / fh
        p_cam = np.linalg.solve(K[m, n], np.array([u, v, 1.0])) * depths[k]
        x, y, z = cam2ego[m, n, :3, :3] @ p_cam + cam2ego[m, n, :3, 3]
        col = math.floor((x - grid.x_min_m) / grid.resolution_m)
        row = math.floor((y - grid.y_min_m) / grid.resolution_m)
        if 0 <= col < grid.W and 0 <= row < grid.H and z_range[0] <= z <= z_range[1]:
            out[m, :, row, col] += prob[m, n, k, i, j] * context[m, n, :, i, j]
            kept += 1
    return out, kept


def test_lss_splat_matches_naive_per_point_accumulation():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    grid = BEVGrid(-10.0, 10.0, -8.0, 8.0, 2.0)  # 8 x 10 cells: coarse, so cells collect several points
    M, N, D, C, C_in, image_hw, feat_hw = 2, 2, 5, 3, 4, (36, 48), (3, 4)
    vt = LSSViewTransformer(in_channels=C_in, bev_channels=C, depth_min_m=1.0, depth_max_m=14.0, depth_bins=D,
                            grid=grid, image_hw=image_hw, feat_hw=feat_hw)  # fmt: skip
    K = np.zeros((M, N, 3, 3))
    K[..., 0, 0], K[..., 1, 1] = rng.uniform(15, 40, (M, N)), rng.uniform(15, 40, (M, N))
    K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = rng.uniform(20, 28, (M, N)), rng.uniform(10, 26, (M, N)), 1.0
    cam2ego = np.tile(np.eye(4), (M, N, 1, 1))
    for m, n in itertools.product(range(M), range(N)):
        cam2ego[m, n, :3, :3] = random_rotation(rng)
        cam2ego[m, n, :3, 3] = rng.uniform(-2, 2, 3)
    feats = torch.randn(M * N, C_in, *feat_hw)
    with torch.no_grad():
        bev, logits = vt(feats, torch.tensor(K, dtype=torch.float32), torch.tensor(cam2ego, dtype=torch.float32))
        prob = logits.softmax(dim=2).double().numpy()
        context = vt.depth_net(feats)[:, D:].view(M, N, C, *feat_hw).double().numpy()
    want, kept = naive_lss(prob, context, K, cam2ego, grid, image_hw, vt.depths_m.double().numpy(), vt.z_range_m)
    total = M * N * D * feat_hw[0] * feat_hw[1]
    assert 0 < kept < total  # some points fall outside the grid or the z range, some inside
    assert (np.abs(want).sum(1) > 0).sum() < kept  # and some cells sum several points
    assert bev.shape == (M, C, grid.H, grid.W)
    np.testing.assert_allclose(bev.double().numpy(), want, rtol=1e-5, atol=1e-5)


def forward_camera(mount_xyz=(1.0, 0.0, 1.6)):
    """A camera looking along +x (camera x = ego -y, camera y = ego -z), f = 64 px, 48 x 128 image."""
    K = torch.tensor([[64.0, 0.0, 64.0], [0.0, 64.0, 24.0], [0.0, 0.0, 1.0]])
    cam2ego = torch.eye(4)
    cam2ego[:3, :3] = torch.tensor(camera_rotation(0.0), dtype=torch.float32)
    cam2ego[:3, 3] = torch.tensor(mount_xyz)
    return K, cam2ego


def test_frustum_point_lands_in_hand_computed_cell():
    K, cam2ego = forward_camera()
    # Feature pixel (row 1, col 5) of the 3 x 8 stride-16 map: image centre u = 5.5 * 16 = 88, v = 1.5 * 16 = 24.
    # Ray in the camera: ((88 - 64) / 64, (24 - 24) / 64, 1) = (0.375, 0, 1); at depth 8 m the ego point is
    # (1 + 8, -0.375 * 8, 1.6) = (9, -3, 1.6): col floor((9 + 50) / 1.25) = 47, row floor((-3 + 50) / 1.25) = 37.
    vt = LSSViewTransformer(in_channels=1, bev_channels=1, depth_min_m=1.0, depth_max_m=21.0, depth_bins=10,
                            grid=TINY_GRID, image_hw=TINY_HW, feat_hw=(3, 8))  # fmt: skip
    assert vt.depths_m[3].item() == pytest.approx(8.0)  # bins of 2 m from 1 m: centres 2, 4, 6, 8, ...
    pts = frustum_to_ego(vt.pixels_uv, vt.depths_m, K, cam2ego)  # (D, fh, fw, 3)
    torch.testing.assert_close(pts[3, 1, 5], torch.tensor([9.0, -3.0, 1.6]))
    assert bev_cell_index(pts[3, 1, 5], TINY_GRID).item() == 37 * TINY_GRID.W + 47
    # Row 2 (v = 40) points down by 16 / 64: at 20 m the point is 5 m below the camera, z = -3.4 < -3: dropped.
    assert pts[9, 2, 5, 2].item() == pytest.approx(1.6 - 0.25 * 20.0)
    assert bev_cell_index(pts[9, 2, 5], TINY_GRID).item() == TINY_GRID.H * TINY_GRID.W

    # The whole module: all depth mass on bin 3 and a feature only at pixel (1, 5) light up exactly that cell.
    assert vt.depth_net.bias is not None
    with torch.no_grad():
        vt.depth_net.weight.zero_()
        vt.depth_net.bias.zero_()
        vt.depth_net.bias[3] = 60.0
        vt.depth_net.weight[10, 0] = 1.0  # context channel = input channel
    feats = torch.zeros(1, 1, 3, 8)
    feats[0, 0, 1, 5] = 2.0
    bev, _ = vt(feats, K[None, None], cam2ego[None, None])
    want = torch.zeros(1, 1, TINY_GRID.H, TINY_GRID.W)
    want[0, 0, 37, 47] = 2.0
    torch.testing.assert_close(bev, want)


def test_lss_geometry_is_fp32_under_autocast():
    K, cam2ego = forward_camera()
    vt = LSSViewTransformer(in_channels=1, bev_channels=1, depth_min_m=1.0, depth_max_m=60.0, depth_bins=59,
                            grid=TINY_GRID, image_hw=TINY_HW, feat_hw=(3, 8))  # fmt: skip
    fp32 = vt.cell_indices(K[None, None], cam2ego[None, None])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        bf16 = vt.cell_indices(K[None, None], cam2ego[None, None])
    assert torch.equal(fp32, bf16)


def blob_bev(grid: BEVGrid, cells: list[tuple[int, int]]) -> torch.Tensor:
    bev = torch.zeros(grid.H, grid.W)
    for r, c in cells:
        bev[r, c] = 1.0
    return bev


def test_warp_identity_leaves_the_present_frame_unchanged():
    grid = BEVGrid(-10.0, 10.0, -8.0, 8.0, 1.0)
    bev = torch.randn(2, 1, 3, grid.H, grid.W)
    out = warp_to_present(bev, torch.eye(4).expand(2, 1, 4, 4), grid)
    torch.testing.assert_close(out, bev)


def test_warp_translation_moves_a_blob_by_whole_cells():
    grid = BEVGrid(-10.0, 10.0, -10.0, 10.0, 1.0)  # 20 x 20
    blob = blob_bev(grid, [(10, 12), (10, 13), (11, 12)])
    # Frame t's ego stood k cells behind (x = -k m) and j cells to the right (y = -j m) of the present ego: what
    # it saw at column c, row r is at column c - k, row r - j in the present frame.
    shifts = [(3, 0), (1, 2), (0, 0)]
    ego_motion = torch.stack([torch.tensor(pose_matrix(-k, -j, 0.0), dtype=torch.float32) for k, j in shifts])
    bev = blob.expand(1, 3, 1, grid.H, grid.W)
    out = warp_to_present(bev, ego_motion[None], grid)
    for t, (k, j) in enumerate(shifts):
        want = torch.roll(blob, shifts=(-j, -k), dims=(0, 1))  # the blob is far from the edges: no wrap-around
        torch.testing.assert_close(out[0, t, 0], want, atol=1e-5, rtol=0)


def test_warp_rotation_turns_an_l_shaped_blob_by_90_degrees():
    grid = BEVGrid(-10.0, 10.0, -10.0, 10.0, 1.0)  # 20 x 20, centred: a quarter turn maps cell centres to centres
    # The L in frame t: a long arm along +x (row 10 = y in [0, 1), columns 11..16 = x in [1, 7)) and a short arm
    # along +y (column 11, rows 11..13).
    L = [(10, c) for c in range(11, 17)] + [(r, 11) for r in range(11, 14)]
    blob = blob_bev(grid, L)
    # Frame t's ego is turned 90 degrees left: its +x is the present +y, its +y the present -x.
    ego_motion = torch.tensor(pose_matrix(0.0, 0.0, math.pi / 2), dtype=torch.float32)
    out = warp_to_present(blob[None, None, None], ego_motion[None, None], grid)[0, 0, 0]
    # Present cell centre (x, y) came from frame-t point (y, -x): cell (row r, col c) <- (row 19 - c, col r).
    want = torch.zeros_like(blob)
    for r, c in L:
        want[c, 19 - r] = 1.0
    torch.testing.assert_close(out, want, atol=1e-5, rtol=0)
    # The long arm now runs along +y (rows) at x just left of 0, the short arm along -x.
    assert out[11:17, 9].sum().item() == pytest.approx(6.0)
    assert out[11, 6:9].sum().item() == pytest.approx(3.0)


def camera_batch(B: int = 2, T: int = 3, *, seed: int = 0) -> dict[str, torch.Tensor]:
    """A batch of random images with the tiny preset's camera rig and ego driving along +x."""
    g = torch.Generator().manual_seed(seed)
    rig = build_rig(DATA_PRESETS["tiny"].camera)
    h, w = TINY_HW
    ego = torch.stack([torch.tensor(pose_matrix(4.0 * t, 0.0, 0.05 * t), dtype=torch.float32) for t in range(-2, 5)])
    return {
        "images": torch.randn(B, T, 6, 3, h, w, generator=g),
        "intrinsics": torch.tensor(rig.K, dtype=torch.float32).expand(B, T, 6, 3, 3),
        "cam2ego": torch.tensor(rig.cam2ego, dtype=torch.float32).expand(B, T, 6, 4, 4),
        "ego_motion": ego.expand(B, 7, 4, 4),
        "depth": torch.rand(B, T, 6, h, w, generator=g) * 70.0,
        "past_instance": torch.randint(0, 4, (B, T, TINY_GRID.H, TINY_GRID.W), generator=g),
        "drivable": torch.rand(B, TINY_GRID.H, TINY_GRID.W, generator=g) > 0.5,
    }


def oracle_config():
    return dataclasses.replace(TINY, encoder=dataclasses.replace(TINY.encoder, input="oracle-bev"))


def test_camera_encoder_forward_shapes_on_tiny_preset():
    enc = build_encoder(TINY, TINY_GRID, TINY_HW, past_frames=3)
    assert isinstance(enc, CameraBEVEncoder)
    out = enc(camera_batch())
    assert out["bev"].shape == (2, TINY.embed_dim, 80, 80)
    assert out["depth_logits"].shape == (2, 3, 6, TINY.encoder.depth_bins, 3, 8)
    assert torch.isfinite(out["bev"]).all()


def test_oracle_encoder_forward_shapes_on_tiny_preset():
    enc = build_encoder(oracle_config(), TINY_GRID, TINY_HW, past_frames=3)
    assert isinstance(enc, OracleBEVEncoder)
    out = enc(camera_batch())
    assert out["bev"].shape == (2, TINY.embed_dim, 80, 80)
    assert torch.isfinite(out["bev"]).all()


def test_depth_targets_take_the_nearest_surface_and_ignore_sky_and_out_of_range():
    depth = torch.zeros(32, 32)  # 2 x 2 patches of 16 x 16 pixels
    depth[0:16, 16:32] = 9.0
    depth[3, 20] = 5.3  # the nearest surface in its patch wins; sky (0) does not count
    depth[16:32, 0:16] = 75.0  # beyond depth_max_m
    depth[16:32, 16:32] = 0.5  # nearer than depth_min_m
    target = depth_targets(depth, (2, 2), depth_min_m=1.0, depth_max_m=61.0, bins=30)  # 2 m bins
    assert target.tolist() == [[IGNORE, 2], [IGNORE, IGNORE]]  # floor((5.3 - 1) / 2) = 2


def test_depth_loss_is_finite_ignores_sky_and_rewards_the_right_bin():
    D, fh, fw = 8, 2, 3
    depth = torch.zeros(2, 32, 48)
    depth[:, :16] = 6.5  # top row of patches at 6.5 m: bin floor((6.5 - 1) / 1) = 5; the bottom row is sky
    kw: DepthRange = {"depth_min_m": 1.0, "depth_max_m": 9.0}
    right = torch.zeros(2, D, fh, fw)
    right[:, 5] = 8.0
    wrong = torch.zeros(2, D, fh, fw)
    wrong[:, 1] = 8.0
    uniform = torch.zeros(2, D, fh, fw)
    l_right, l_wrong, l_uniform = (depth_loss(x, depth, **kw) for x in (right, wrong, uniform))
    assert torch.isfinite(l_right) and l_right < l_uniform < l_wrong
    assert l_uniform.item() == pytest.approx(math.log(D))
    # Whatever the logits say at sky pixels, the loss does not change.
    noisy = right.clone()
    noisy[:, :, 1] = torch.randn(2, D, fw) * 10
    torch.testing.assert_close(depth_loss(noisy, depth, **kw), l_right)
    # All sky: zero, finite, and backward still works.
    logits = torch.randn(2, D, fh, fw, requires_grad=True)
    loss = depth_loss(logits, torch.zeros_like(depth), **kw)
    loss.backward()
    assert loss.item() == 0.0 and logits.grad is not None


@pytest.mark.parametrize("input_kind", ["cameras", "oracle-bev"])
def test_gradients_reach_every_encoder_parameter(input_kind):
    cfg = TINY if input_kind == "cameras" else oracle_config()
    torch.manual_seed(0)
    enc = build_encoder(cfg, TINY_GRID, TINY_HW, past_frames=3)
    batch = camera_batch()
    out = enc(batch)
    loss = (out["bev"] * torch.randn_like(out["bev"])).mean()
    if input_kind == "cameras":
        kw: DepthRange = {"depth_min_m": cfg.encoder.depth_min_m, "depth_max_m": cfg.encoder.depth_max_m}
        loss = loss + depth_loss(out["depth_logits"], batch["depth"], **kw)
    loss.backward()
    missing = [n for n, p in enc.named_parameters() if p.grad is None or not p.grad.abs().sum() > 0]
    assert not missing, f"no gradient for {missing}"
