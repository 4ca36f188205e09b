"""VGGT = Aggregator + camera head + DPT depth head + DPT point head (no track head).

`VGGT()` with the default config is VGGT-1B: its `state_dict` has the key names and shapes of the
official facebook/VGGT-1B checkpoint minus `track_head.*`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torch import Tensor, nn

from mix3d_core.dataclass_dict import DictConfig

from .aggregator import PATCH_EMBEDS, Aggregator
from .camera_head import CameraHead
from .dinov2 import DINOV2_VARIANTS
from .dpt_head import DPTHead


# the VGGTConfig fields that are Aggregator arguments of the same name
_AGGREGATOR_FIELDS = ("img_size", "patch_size", "embed_dim", "depth", "num_heads", "mlp_ratio", "num_register_tokens",
                      "patch_embed", "aa_order", "aa_block_size", "qk_norm", "rope_freq", "init_values")


@dataclass(frozen=True)
class VGGTConfig(DictConfig):
    """`to_dict` / `from_dict(d, base=...)` come from `DictConfig` (the field defaults are VGGT-1B)."""

    # Aggregator (official argument names)
    img_size: int = 518
    patch_size: int = 14
    embed_dim: int = 1024
    depth: int = 24
    num_heads: int = 16
    mlp_ratio: float = 4.0
    num_register_tokens: int = 4
    patch_embed: str = "dinov2_vitl14_reg"
    qk_norm: bool = True
    rope_freq: float = 100.0
    init_values: float = 0.01
    aa_order: tuple[str, ...] = ("frame", "global")
    aa_block_size: int = 1
    # Heads
    enable_camera: bool = True
    enable_depth: bool = True
    enable_point: bool = True
    camera_trunk_depth: int = 4
    camera_num_heads: int = 16
    camera_mlp_ratio: float = 4.0
    dpt_features: int = 256
    dpt_out_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    dpt_intermediate_layer_idx: tuple[int, int, int, int] = (4, 11, 17, 23)
    dpt_head_features_2: int = 32

    def __post_init__(self) -> None:
        # JSON gives lists; keep the dataclass hashable and comparable.
        for name in ("aa_order", "dpt_out_channels", "dpt_intermediate_layer_idx"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        positive = ("img_size", "patch_size", "embed_dim", "depth", "num_heads", "aa_block_size",
                    "camera_num_heads", "dpt_features", "dpt_head_features_2")
        for name in positive:
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"VGGTConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.mlp_ratio <= 0 or self.camera_mlp_ratio <= 0:
            raise ValueError("VGGTConfig.mlp_ratio and camera_mlp_ratio must be > 0")
        if self.num_register_tokens < 0 or self.camera_trunk_depth < 0:
            raise ValueError("VGGTConfig.num_register_tokens and camera_trunk_depth must be >= 0")
        if self.img_size % self.patch_size:
            raise ValueError(f"VGGTConfig.img_size {self.img_size} is not a multiple of patch_size {self.patch_size}")
        if self.patch_embed not in PATCH_EMBEDS:
            raise ValueError(f"VGGTConfig.patch_embed {self.patch_embed!r} not in {PATCH_EMBEDS}")
        if self.patch_embed != "conv" and DINOV2_VARIANTS[self.patch_embed].embed_dim != self.embed_dim:
            raise ValueError(
                f"VGGTConfig.embed_dim {self.embed_dim} does not match {self.patch_embed} "
                f"({DINOV2_VARIANTS[self.patch_embed].embed_dim})"
            )
        if self.embed_dim % self.num_heads:
            raise ValueError(f"VGGTConfig.embed_dim {self.embed_dim} not divisible by num_heads {self.num_heads}")
        if self.rope_freq > 0 and (self.embed_dim // self.num_heads) % 4:
            raise ValueError("VGGTConfig: 2D RoPE needs a head dim (embed_dim / num_heads) divisible by 4")
        if sorted(self.aa_order) != ["frame", "global"]:
            raise ValueError(f"VGGTConfig.aa_order must contain 'frame' and 'global' once each, got {self.aa_order}")
        if self.depth % self.aa_block_size:
            raise ValueError(f"VGGTConfig.depth {self.depth} not divisible by aa_block_size {self.aa_block_size}")
        if (2 * self.embed_dim) % self.camera_num_heads:
            raise ValueError(f"VGGTConfig: 2*embed_dim not divisible by camera_num_heads {self.camera_num_heads}")
        if len(self.dpt_out_channels) != 4 or any(c <= 0 for c in self.dpt_out_channels):
            raise ValueError(f"VGGTConfig.dpt_out_channels must be 4 positive ints, got {self.dpt_out_channels}")
        idx = self.dpt_intermediate_layer_idx
        if len(idx) != 4 or any(not 0 <= i < self.depth for i in idx):
            raise ValueError(f"VGGTConfig.dpt_intermediate_layer_idx must be 4 indices in [0, {self.depth}), got {idx}")
        if self.dpt_features % 2:
            raise ValueError(f"VGGTConfig.dpt_features must be even, got {self.dpt_features}")

    @classmethod
    def full(cls) -> "VGGTConfig":
        """VGGT-1B, the official facebook/VGGT-1B architecture."""
        return cls()

    @classmethod
    def tiny(cls) -> "VGGTConfig":
        """~1.3 M parameters, 224x224 images (16x16 patches of 14 px); runs on a CPU in tens of ms.

        224 px, not 112: in the sim's workspace-framed primary view a patch then spans ~3 cm of
        table, and the object-centric pretraining (`mix3d pretrain-geometry`) localises objects
        within a patch; at 112 px (8x8 patches) a carrot was ~8x3 pixels, under one patch."""
        return cls(
            img_size=224,
            embed_dim=64,
            depth=2,
            num_heads=4,
            num_register_tokens=4,
            patch_embed="conv",
            camera_trunk_depth=1,
            camera_num_heads=4,
            dpt_features=32,
            dpt_out_channels=(32, 64, 128, 128),
            dpt_intermediate_layer_idx=(0, 0, 1, 1),
            dpt_head_features_2=16,
        )

    @property
    def patch_start_idx(self) -> int:
        return 1 + self.num_register_tokens

    @property
    def feature_dim(self) -> int:
        """Channels of a geometry token (frame + global halves)."""
        return 2 * self.embed_dim

    def aggregator_kwargs(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in _AGGREGATOR_FIELDS}


class VGGT(nn.Module):
    def __init__(self, config: VGGTConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or VGGTConfig.full()
        dim_in = 2 * cfg.embed_dim
        self.aggregator = Aggregator(**cfg.aggregator_kwargs())
        self.camera_head = (
            CameraHead(
                dim_in=dim_in,
                trunk_depth=cfg.camera_trunk_depth,
                num_heads=cfg.camera_num_heads,
                mlp_ratio=cfg.camera_mlp_ratio,
            )
            if cfg.enable_camera
            else None
        )
        dpt = dict(
            dim_in=dim_in,
            patch_size=cfg.patch_size,
            features=cfg.dpt_features,
            out_channels=cfg.dpt_out_channels,
            intermediate_layer_idx=cfg.dpt_intermediate_layer_idx,
            head_features_2=cfg.dpt_head_features_2,
        )
        self.point_head = (
            DPTHead(**dpt, output_dim=4, activation="inv_log", conf_activation="expp1") if cfg.enable_point else None
        )
        self.depth_head = (
            DPTHead(**dpt, output_dim=2, activation="exp", conf_activation="expp1") if cfg.enable_depth else None
        )

    def forward(self, images: Tensor, dense: bool = True) -> dict[str, Tensor | list[Tensor]]:
        """images [B, S, 3, H, W] (or [S, 3, H, W]) in [0, 1] ->

        pose_enc [B, S, 9] (+ pose_enc_list, one per refinement iteration), depth [B, S, H, W, 1],
        depth_conf [B, S, H, W], world_points [B, S, H, W, 3], world_points_conf [B, S, H, W];
        keys of disabled heads are absent. `dense=False` skips the full-resolution DPT heads (depth
        and point map) for this call: pretraining steps that supervise only the camera and the
        tokens, where those heads would cost most of the step.
        """
        if images.ndim == 4:
            images = images.unsqueeze(0)
        tokens_list, patch_start_idx = self.aggregator(images)
        out: dict[str, Tensor | list[Tensor]] = {}
        if self.camera_head is not None:
            pose_list = self.camera_head(tokens_list)
            out["pose_enc"] = pose_list[-1]
            out["pose_enc_list"] = pose_list
        if self.depth_head is not None and dense:
            out["depth"], out["depth_conf"] = self.depth_head(
                tokens_list, images=images, patch_start_idx=patch_start_idx
            )
        if self.point_head is not None and dense:
            out["world_points"], out["world_points_conf"] = self.point_head(
                tokens_list, images=images, patch_start_idx=patch_start_idx
            )
        return out
