"""The BEVFormer-style temporal BEV encoder (the paper's second encoder): learned BEV queries read the camera
features through spatial cross-attention (SCA) and the previous frame's BEV through temporal self-attention
(TSA), recurrently over the T_in input frames; the present frame's BEV is F0.

SCA (BEVFormer): each query's pillar of reference points at a few heights is projected into every camera with
`intrinsics` and `cam2ego`; around each projection inside a camera, deformable sampling (grid_sample) of that
camera's features; the sum over the cameras that see some point of the pillar is divided by their number. TSA:
deformable attention whose values are the previous frame's BEV aligned to the current ego frame with
`ego_motion` (the queries themselves at the first frame, as BEVFormer without history).

As BEVFormer's training does, the past frames' BEVs (backbone included) are computed without gradients: only
the present frame trains the encoder, which makes a step about as cheap as one frame's backward pass. The
queries may sit on a grid coarser than the labels' (`bevformer_stride`); F0 is then upsampled bilinearly.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from fiptr.config import EncoderConfig
from fiptr.model.attention import DeformableAttention
from fiptr.model.encoder.backbone import STRIDES, LSSNeck, build_backbone
from fiptr.model.encoder.temporal import invert_rigid, present_cell_centres, warp_to_present
from simdata.geometry import BEVGrid


def pillar_points(grid: BEVGrid, heights_m: tuple[float, ...]) -> Tensor:
    """[H W, Z, 3] ego (x, y, z) of every cell centre (row-major, rows along y) at each of the Z heights."""
    xy = present_cell_centres(grid)[..., :2].reshape(-1, 1, 2).expand(-1, len(heights_m), 2)
    z = torch.tensor(heights_m, dtype=torch.float32).view(1, -1, 1).expand(xy.shape[0], -1, 1)
    return torch.cat([xy, z], dim=-1)


def project_to_cameras(points: Tensor, intrinsics: Tensor, cam2ego: Tensor, image_hw: tuple[int, int],
                       min_depth_m: float = 0.1) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Where ego points land in each camera.

    Args:
        points: [P, Z, 3] ego points.
        intrinsics: [M, N, 3, 3]; cam2ego: [M, N, 4, 4] (camera x right, y down, z forward).
        image_hw: (h, w) pixels; pixel k spans [k, k + 1) as simdata.cameras.

    Returns:
        uv: [M, N, P, Z, 2] image position normalised to [0, 1] (u / w, v / h).
        visible: [M, N, P, Z] bool, in front of the camera (depth > min_depth_m) and inside the image.
    """
    h, w = image_hw
    ego2cam = invert_rigid(cam2ego.float())  # (M, N, 4, 4)
    cam = torch.einsum("mnij,pzj->mnpzi", ego2cam[..., :3, :3], points) + ego2cam[..., None, None, :3, 3]
    depth = cam[..., 2]
    pix = torch.einsum("mnij,mnpzj->mnpzi", intrinsics.float(), cam)
    uv = pix[..., :2] / depth.clamp_min(min_depth_m)[..., None]
    uv = uv / torch.tensor([w, h], dtype=uv.dtype, device=uv.device)
    visible = (depth > min_depth_m) & (uv >= 0).all(-1) & (uv < 1).all(-1)
    return uv, visible


def previous_to_current(ego_motion: Tensor, t: int) -> Tensor:
    """[B, 4, 4] rigid map from frame t-1's ego frame to frame t's, given each frame's pose in the present frame
    (ego_motion [B, T, 4, 4]): frame t-1 -> present -> frame t."""
    return invert_rigid(ego_motion[:, t]) @ ego_motion[:, t - 1]


class SpatialCrossAttention(nn.Module):
    """BEV queries [B, L, C] read image features [B, N, C, fh, fw] around their pillars' projections.

    Per head, each of the Z reference points has `points` sampling offsets (in feature pixels) and weights,
    softmax-normalised over the Z x points samples; samples of a point a camera does not see weigh 0. The result
    is averaged over the cameras that see some point of the query's pillar; a query that no camera sees gets
    nothing from the images (its output is output_proj's bias).
    """

    def __init__(self, *, embed_dim: int, heads: int, points: int, heights: int) -> None:
        super().__init__()
        self.heads, self.points, self.heights = heads, points, heights
        self.value_proj = nn.Linear(embed_dim, embed_dim)
        self.sampling_offsets = nn.Linear(embed_dim, heads * heights * points * 2)
        self.attention_weights = nn.Linear(embed_dim, heads * heights * points)
        self.output_proj = nn.Linear(embed_dim, embed_dim)
        nn.init.zeros_(self.sampling_offsets.weight)
        nn.init.uniform_(self.sampling_offsets.bias, -1.0, 1.0)  # a pixel around each projection
        nn.init.zeros_(self.attention_weights.weight)
        nn.init.zeros_(self.attention_weights.bias)

    def forward(self, query: Tensor, feats: Tensor, uv: Tensor, visible: Tensor) -> Tensor:
        """query [B, L, C], feats [B, N, C, fh, fw], uv [B, N, L, Z, 2] in [0, 1], visible [B, N, L, Z] -> [B, L, C].

        As BEVFormer does, each camera samples only for the queries whose pillar it sees (a surround rig sees a
        query from ~1.1 of its 6 cameras): they are gathered into L' <= L slots per camera, padded with
        zero-weight slots, and the results are scattered back.
        """
        B, L, C = query.shape
        N, fh, fw = feats.shape[1], feats.shape[-2], feats.shape[-1]
        M, Z, K = self.heads, self.heights, self.points
        seen = visible.any(-1)  # (B, N, L): the camera sees some point of the pillar
        slots = int(seen.sum(-1).max())
        if slots == 0:
            return self.output_proj(query.new_zeros(B, L, C))
        # per camera the indices of the queries it sees first, then unseen ones as padding
        order = torch.argsort(seen.to(torch.int8), dim=-1, descending=True, stable=True)[..., :slots]  # (B, N, L')

        offsets = self.sampling_offsets(query).view(B, L, M, Z, K, 2)
        offsets = offsets / torch.tensor([fw, fh], dtype=offsets.dtype, device=offsets.device)
        weights = self.attention_weights(query).view(B, L, M, Z * K).softmax(-1).view(B, L, M, Z, K)
        offsets = torch.gather(offsets[:, None].expand(B, N, L, M, Z, K, 2), 2,
                               order.view(B, N, slots, 1, 1, 1, 1).expand(B, N, slots, M, Z, K, 2))  # fmt: skip
        weights = torch.gather(weights[:, None].expand(B, N, L, M, Z, K), 2,
                               order.view(B, N, slots, 1, 1, 1).expand(B, N, slots, M, Z, K))  # fmt: skip
        uv = torch.gather(uv, 2, order.view(B, N, slots, 1, 1).expand(B, N, slots, Z, 2))
        vis = torch.gather(visible, 2, order.view(B, N, slots, 1).expand(B, N, slots, Z))  # padding: all False
        values = self.value_proj(feats.flatten(3).transpose(2, 3))  # (B, N, fh fw, C)
        values = values.transpose(2, 3).reshape(B * N * M, C // M, fh, fw)
        loc = uv[:, :, :, None, :, None, :] + offsets  # (B, N, L', M, Z, K, 2)
        grid = (2 * loc - 1).permute(0, 1, 3, 2, 4, 5, 6).reshape(B * N * M, slots, Z * K, 2)
        sampled = F.grid_sample(values, grid.to(values.dtype), mode="bilinear", padding_mode="zeros",
                                align_corners=False)  # (B N M, C/M, L', Z K)  # fmt: skip
        w = weights * vis[:, :, :, None, :, None].to(weights.dtype)  # (B, N, L', M, Z, K)
        w = w.permute(0, 1, 3, 2, 4, 5).reshape(B * N * M, 1, slots, Z * K)
        cams = (sampled * w.to(sampled.dtype)).sum(-1).view(B, N, C, slots)
        src = cams.permute(0, 2, 1, 3).reshape(B, C, N * slots)
        total = src.new_zeros(B, C, L).scatter_add_(2, order.reshape(B, 1, N * slots).expand(B, C, -1), src)
        out = total / seen.sum(1).clamp_min(1).to(total.dtype)[:, None]  # (B, C, L)
        return self.output_proj(out.transpose(1, 2))


class BEVFormerLayer(nn.Module):
    """TSA -> add & norm -> SCA -> add & norm -> FFN -> add & norm (BEVFormer's encoder layer)."""

    def __init__(self, *, embed_dim: int, heads: int, points: int, heights: int, ffn_dim: int) -> None:
        super().__init__()
        self.tsa = DeformableAttention(embed_dim=embed_dim, heads=heads, points=points)
        self.sca = SpatialCrossAttention(embed_dim=embed_dim, heads=heads, points=points, heights=heights)
        self.ffn = nn.Sequential(nn.Linear(embed_dim, ffn_dim), nn.ReLU(inplace=True), nn.Linear(ffn_dim, embed_dim))
        self.norms = nn.ModuleList([nn.LayerNorm(embed_dim) for _ in range(3)])

    def forward(self, q: Tensor, pos: Tensor, ref: Tensor, prev: Tensor, feats: Tensor, uv: Tensor,
                visible: Tensor) -> Tensor:  # fmt: skip
        q = self.norms[0](q + self.tsa(q + pos, ref, prev))
        q = self.norms[1](q + self.sca(q + pos, feats, uv, visible))
        return self.norms[2](q + self.ffn(q))


class BEVFormerEncoder(nn.Module):
    """Surround images of T_in frames -> F0 [B, embed_dim, H, W], recurrently (same batch keys as
    CameraBEVEncoder; no depth logits).

    Args:
        cfg: backbone widths, neck channels, feature stride, and the BEVFormer fields (layers, heights).
        embed_dim: C of the BEV queries and F0.
        grid: the BEV grid (one query per cell).
        image_hw: camera image (h, w).
        past_frames: T_in.
    """

    pillars: Tensor  # (H W, Z, 3) ego points, fixed by the config
    reference_points: Tensor  # (H W, 2) normalised cell centres for TSA

    def __init__(self, *, cfg: EncoderConfig, embed_dim: int, grid: BEVGrid, image_hw: tuple[int, int],
                 past_frames: int, heads: int = 4, points: int = 2) -> None:  # fmt: skip
        super().__init__()
        s = cfg.bevformer_stride
        if grid.H % s or grid.W % s:
            raise ValueError(f"encoder.bevformer_stride {s} must divide the {grid.H} x {grid.W} grid")
        self.label_hw, self.stride = (grid.H, grid.W), s
        grid = dataclasses.replace(grid, resolution_m=grid.resolution_m * s)  # the queries' grid
        self.grid, self.image_hw, self.past_frames = grid, image_hw, past_frames
        self.first_level = STRIDES.index(cfg.feature_stride)
        self.backbone = build_backbone(cfg)
        self.neck = LSSNeck(self.backbone.channels[self.first_level :], cfg.neck_channels)
        self.feat_proj = nn.Conv2d(cfg.neck_channels, embed_dim, 1)
        self.bev_queries = nn.Parameter(torch.randn(grid.H * grid.W, embed_dim) * 0.02)
        self.bev_pos = nn.Parameter(torch.randn(grid.H * grid.W, embed_dim) * 0.02)
        self.layers = nn.ModuleList([
            BEVFormerLayer(embed_dim=embed_dim, heads=heads, points=points, heights=len(cfg.pillar_heights_m),
                           ffn_dim=2 * embed_dim)
            for _ in range(cfg.bevformer_layers)
        ])  # fmt: skip
        self.register_buffer("pillars", pillar_points(grid, cfg.pillar_heights_m), persistent=False)
        ref = pillar_points(grid, (0.0,))[:, 0, :2]
        ref = (ref - torch.tensor([grid.x_min_m, grid.y_min_m])) / torch.tensor(
            [grid.x_max_m - grid.x_min_m, grid.y_max_m - grid.y_min_m]
        )
        self.register_buffer("reference_points", ref, persistent=False)

    def forward(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        images = batch["images"]
        B, T, N = images.shape[:3]
        if T != self.past_frames:
            raise ValueError(f"BEVFormerEncoder was built for {self.past_frames} past frames, got {T}")
        with torch.autocast(images.device.type, enabled=False):  # projections in fp32
            uv, visible = project_to_cameras(self.pillars, batch["intrinsics"].flatten(0, 1),
                                             batch["cam2ego"].flatten(0, 1), self.image_hw)  # fmt: skip
        uv, visible = uv.view(B, T, *uv.shape[1:]), visible.view(B, T, *visible.shape[1:])
        motion = batch["ego_motion"][:, :T].float()  # frame t's pose in the present frame
        ref = self.reference_points[None].expand(B, -1, -1)
        pos = self.bev_pos[None]
        bev: Tensor | None = None
        for t in range(T):
            with torch.set_grad_enabled(torch.is_grad_enabled() and t == T - 1):
                bev = self.frame_bev(images[:, t], bev, motion, t, uv[:, t], visible[:, t], ref, pos)
        assert bev is not None
        if self.stride > 1:
            bev = F.interpolate(bev, size=self.label_hw, mode="bilinear", align_corners=False)
        return {"bev": bev}

    def frame_bev(self, images: Tensor, bev: Tensor | None, motion: Tensor, t: int, uv: Tensor, visible: Tensor,
                  ref: Tensor, pos: Tensor) -> Tensor:  # fmt: skip
        """Frame t's BEV [B, C, H, W] on the queries' grid from its images [B, N, 3, h, w] and frame t-1's BEV."""
        B, N = images.shape[:2]
        H, W = self.grid.H, self.grid.W
        levels = self.backbone(images.flatten(0, 1))
        feats = self.feat_proj(self.neck(*levels[self.first_level :]))  # (B N, C, fh, fw)
        feats = feats.view(B, N, *feats.shape[1:])
        q = self.bev_queries[None].expand(B, -1, -1)
        if bev is None:
            prev = q.transpose(1, 2).reshape(B, -1, H, W)
        else:  # frame t-1's BEV in frame t's ego frame
            prev = warp_to_present(bev[:, None], previous_to_current(motion, t)[:, None], self.grid)[:, 0]
        for layer in self.layers:
            q = layer(q, pos, ref, prev, feats, uv, visible)
        return q.transpose(1, 2).reshape(B, -1, H, W)
