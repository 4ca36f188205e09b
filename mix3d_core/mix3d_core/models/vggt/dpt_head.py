"""DPT dense head of VGGT (depth and world points), key names as official `vggt/heads/dpt_head.py`.

Four aggregator layers are normalised, projected, resampled to 4x / 2x / 1x / 0.5x the patch grid,
fused coarse-to-fine by RefineNet blocks, upsampled to the image size and decoded per pixel.
"""
from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .head_act import activate_head


def create_uv_grid(width: int, height: int, aspect_ratio: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Pixel-centre coordinates normalised by the image diagonal: [height, width, 2] (u, v)."""
    diag = (aspect_ratio**2 + 1.0) ** 0.5
    span_x, span_y = aspect_ratio / diag, 1.0 / diag
    ex, ey = span_x * (width - 1) / width, span_y * (height - 1) / height
    xs = torch.linspace(-ex, ex, width, dtype=dtype, device=device)
    ys = torch.linspace(-ey, ey, height, dtype=dtype, device=device)
    uu, vv = torch.meshgrid(xs, ys, indexing="xy")  # [H, W] each
    return torch.stack((uu, vv), dim=-1)  # [H, W, 2]


def _sincos_1d(dim: int, pos: Tensor, omega_0: float = 100.0) -> Tensor:
    omega = torch.arange(dim // 2, dtype=torch.double, device=pos.device) / (dim / 2.0)
    omega = 1.0 / omega_0**omega  # [dim/2]
    out = torch.outer(pos.reshape(-1).double(), omega)  # [M, dim/2]
    return torch.cat([out.sin(), out.cos()], dim=1).float()  # [M, dim]


def position_grid_to_embed(grid: Tensor, embed_dim: int, omega_0: float = 100.0) -> Tensor:
    """[H, W, 2] coordinates -> [H, W, embed_dim] sin/cos embedding (x half, then y half)."""
    h, w, _ = grid.shape
    flat = grid.reshape(-1, 2)  # [H*W, 2]
    half = embed_dim // 2
    emb = torch.cat([_sincos_1d(half, flat[:, 0], omega_0), _sincos_1d(half, flat[:, 1], omega_0)], dim=-1)
    return emb.view(h, w, embed_dim)  # [H, W, D]


def add_pos_embed(x: Tensor, width: int, height: int, ratio: float = 0.1) -> Tensor:
    """x [N, C, h, w] + ratio * uv sin/cos embedding of its own grid (image aspect width/height)."""
    grid = create_uv_grid(x.shape[-1], x.shape[-2], aspect_ratio=width / height, dtype=x.dtype, device=x.device)
    emb = position_grid_to_embed(grid, x.shape[1]).to(x.dtype) * ratio  # [h, w, C]
    return x + emb.permute(2, 0, 1)[None]  # [N, C, h, w]


class ResidualConvUnit(nn.Module):
    def __init__(self, features: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, kernel_size=3, stride=1, padding=1, bias=True)
        self.conv2 = nn.Conv2d(features, features, kernel_size=3, stride=1, padding=1, bias=True)

    def forward(self, x: Tensor) -> Tensor:
        # The official unit applies an in-place ReLU to its input first, so its skip connection
        # carries relu(x); we reproduce that result without the in-place op.
        x = F.relu(x)
        return self.conv2(F.relu(self.conv1(x))) + x


class FeatureFusionBlock(nn.Module):
    def __init__(self, features: int, has_residual: bool = True) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, kernel_size=1, stride=1, padding=0, bias=True)
        self.has_residual = has_residual
        if has_residual:
            self.resConfUnit1 = ResidualConvUnit(features)
        self.resConfUnit2 = ResidualConvUnit(features)

    def forward(self, x: Tensor, skip: Tensor | None = None, size: Sequence[int] | None = None) -> Tensor:
        if self.has_residual and skip is not None:
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        else:
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


class DPTHead(nn.Module):
    def __init__(
        self,
        dim_in: int,
        patch_size: int = 14,
        output_dim: int = 4,
        activation: str = "inv_log",
        conf_activation: str = "expp1",
        features: int = 256,
        out_channels: Sequence[int] = (256, 512, 1024, 1024),
        intermediate_layer_idx: Sequence[int] = (4, 11, 17, 23),
        pos_embed: bool = True,
        head_features_2: int = 32,
    ) -> None:
        super().__init__()
        if len(out_channels) != 4 or len(intermediate_layer_idx) != 4:
            raise ValueError("DPTHead needs exactly 4 out_channels and 4 intermediate_layer_idx")
        self.patch_size = patch_size
        self.activation = activation
        self.conf_activation = conf_activation
        self.pos_embed = pos_embed
        self.intermediate_layer_idx = tuple(intermediate_layer_idx)

        self.norm = nn.LayerNorm(dim_in)
        self.projects = nn.ModuleList(nn.Conv2d(dim_in, oc, kernel_size=1, stride=1, padding=0) for oc in out_channels)
        c = out_channels
        self.resize_layers = nn.ModuleList(
            [
                nn.ConvTranspose2d(c[0], c[0], kernel_size=4, stride=4, padding=0),
                nn.ConvTranspose2d(c[1], c[1], kernel_size=2, stride=2, padding=0),
                nn.Identity(),
                nn.Conv2d(c[3], c[3], kernel_size=3, stride=2, padding=1),
            ]
        )
        self.scratch = nn.Module()
        for i, oc in enumerate(out_channels, start=1):
            rn = nn.Conv2d(oc, features, kernel_size=3, stride=1, padding=1, bias=False)
            setattr(self.scratch, f"layer{i}_rn", rn)
        self.scratch.refinenet1 = FeatureFusionBlock(features)
        self.scratch.refinenet2 = FeatureFusionBlock(features)
        self.scratch.refinenet3 = FeatureFusionBlock(features)
        self.scratch.refinenet4 = FeatureFusionBlock(features, has_residual=False)
        self.scratch.output_conv1 = nn.Conv2d(features, features // 2, kernel_size=3, stride=1, padding=1)
        self.scratch.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, head_features_2, kernel_size=3, stride=1, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(head_features_2, output_dim, kernel_size=1, stride=1, padding=0),
        )

    def forward(
        self,
        aggregated_tokens_list: list[Tensor],
        images: Tensor,
        patch_start_idx: int,
        frames_chunk_size: int | None = 8,
    ) -> tuple[Tensor, Tensor]:
        """-> (values [B, S, H, W, output_dim-1], confidence [B, S, H, W]); frames run in chunks."""
        s = images.shape[1]
        if frames_chunk_size is None or frames_chunk_size >= s:
            return self._forward_frames(aggregated_tokens_list, images, patch_start_idx, 0, s)
        if frames_chunk_size < 1:
            raise ValueError(f"DPTHead: frames_chunk_size must be >= 1, got {frames_chunk_size}")
        preds, confs = [], []
        for start in range(0, s, frames_chunk_size):
            p, c = self._forward_frames(
                aggregated_tokens_list, images, patch_start_idx, start, min(start + frames_chunk_size, s)
            )
            preds.append(p)
            confs.append(c)
        return torch.cat(preds, dim=1), torch.cat(confs, dim=1)

    def _forward_frames(
        self, tokens_list: list[Tensor], images: Tensor, patch_start_idx: int, start: int, end: int
    ) -> tuple[Tensor, Tensor]:
        b, _, _, h, w = images.shape
        s = end - start
        ph, pw = h // self.patch_size, w // self.patch_size
        feats = []
        for i, layer_idx in enumerate(self.intermediate_layer_idx):
            x = tokens_list[layer_idx][:, start:end, patch_start_idx:]  # [B, s, P, 2C]
            x = self.norm(x.reshape(b * s, -1, x.shape[-1]))  # [B*s, P, 2C]
            x = x.permute(0, 2, 1).reshape(b * s, x.shape[-1], ph, pw)  # [B*s, 2C, ph, pw]
            x = self.projects[i](x)
            if self.pos_embed:
                x = add_pos_embed(x, w, h)
            feats.append(self.resize_layers[i](x))
        out = self._fuse(feats)  # [B*s, F/2, 8ph, 8pw]
        out = F.interpolate(out, size=(ph * self.patch_size, pw * self.patch_size), mode="bilinear", align_corners=True)
        if self.pos_embed:
            out = add_pos_embed(out, w, h)
        out = self.scratch.output_conv2(out)  # [B*s, output_dim, H, W]
        preds, conf = activate_head(out, activation=self.activation, conf_activation=self.conf_activation)
        return preds.view(b, s, *preds.shape[1:]), conf.view(b, s, *conf.shape[1:])

    def _fuse(self, feats: list[Tensor]) -> Tensor:
        sc = self.scratch
        l1, l2, l3, l4 = sc.layer1_rn(feats[0]), sc.layer2_rn(feats[1]), sc.layer3_rn(feats[2]), sc.layer4_rn(feats[3])
        out = sc.refinenet4(l4, size=l3.shape[2:])
        out = sc.refinenet3(out, l3, size=l2.shape[2:])
        out = sc.refinenet2(out, l2, size=l1.shape[2:])
        out = sc.refinenet1(out, l1)
        return sc.output_conv1(out)
