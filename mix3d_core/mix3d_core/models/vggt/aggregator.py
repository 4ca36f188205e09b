"""VGGT Aggregator: per-frame patch embedding, then alternating frame / global attention.

Same constructor arguments, key names and output as the official `vggt/models/aggregator.py`:
input [B, S, 3, H, W] in [0, 1] (ImageNet normalisation happens inside); output
(list of per-layer tokens [B, S, P, 2C] = concat(frame tokens, global tokens), patch_start_idx).
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from .dinov2 import DINOV2_VARIANTS, build_dinov2
from .layers import Block, PatchEmbed, RotaryPositionEmbedding2D, patch_positions

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
PATCH_EMBEDS = ("conv", *DINOV2_VARIANTS)


def first_vs_rest(token: Tensor, batch: int, frames: int) -> Tensor:
    """[1, 2, X, C] learned tokens -> [B*S, X, C]: slot 0 for frame 0, slot 1 for every other frame.

    This is how VGGT tells the reference (first) frame, whose camera defines the world frame,
    from the others.
    """
    first = token[:, 0:1].expand(batch, 1, *token.shape[2:])  # [B, 1, X, C]
    rest = token[:, 1:2].expand(batch, frames - 1, *token.shape[2:])  # [B, S-1, X, C]
    return torch.cat([first, rest], dim=1).reshape(batch * frames, *token.shape[2:])  # [B*S, X, C]


class Aggregator(nn.Module):
    def __init__(
        self,
        img_size: int = 518,
        patch_size: int = 14,
        embed_dim: int = 1024,
        depth: int = 24,
        num_heads: int = 16,
        mlp_ratio: float = 4.0,
        num_register_tokens: int = 4,
        qkv_bias: bool = True,
        proj_bias: bool = True,
        ffn_bias: bool = True,
        patch_embed: str = "dinov2_vitl14_reg",
        aa_order: Sequence[str] = ("frame", "global"),
        aa_block_size: int = 1,
        qk_norm: bool = True,
        rope_freq: float = 100,
        init_values: float = 0.01,
    ) -> None:
        super().__init__()
        if patch_embed not in PATCH_EMBEDS:
            raise ValueError(f"Aggregator: patch_embed {patch_embed!r} not in {PATCH_EMBEDS}")
        if patch_embed != "conv" and DINOV2_VARIANTS[patch_embed].embed_dim != embed_dim:
            raise ValueError(
                f"Aggregator: {patch_embed} gives {DINOV2_VARIANTS[patch_embed].embed_dim}-d tokens, "
                f"but embed_dim={embed_dim}"
            )
        if sorted(aa_order) != ["frame", "global"]:
            raise ValueError(f"Aggregator: aa_order must order 'frame' and 'global' once each, got {aa_order}")
        if depth % aa_block_size:
            raise ValueError(f"Aggregator: depth ({depth}) must be divisible by aa_block_size ({aa_block_size})")
        if num_register_tokens < 0:
            raise ValueError(f"Aggregator: num_register_tokens must be >= 0, got {num_register_tokens}")

        if patch_embed == "conv":
            self.patch_embed: nn.Module = PatchEmbed(img_size, patch_size, 3, embed_dim)
        else:
            self.patch_embed = build_dinov2(
                patch_embed, img_size=img_size, patch_size=patch_size, num_register_tokens=num_register_tokens
            )

        self.rope = RotaryPositionEmbedding2D(frequency=rope_freq) if rope_freq > 0 else None

        def make_blocks() -> nn.ModuleList:
            return nn.ModuleList(
                Block(dim=embed_dim, num_heads=num_heads, mlp_ratio=mlp_ratio, qkv_bias=qkv_bias, proj_bias=proj_bias,
                      ffn_bias=ffn_bias, init_values=init_values, qk_norm=qk_norm, rope=self.rope)
                for _ in range(depth))

        self.frame_blocks = make_blocks()
        self.global_blocks = make_blocks()

        self.embed_dim = embed_dim
        self.depth = depth
        self.aa_order = tuple(aa_order)
        self.patch_size = patch_size
        self.aa_block_size = aa_block_size
        self.aa_block_num = depth // aa_block_size
        self.num_register_tokens = num_register_tokens
        # Gradient checkpointing of the attention blocks (off by default; turn on to train).
        self.use_checkpoint = False

        # index 0: first frame, index 1: all other frames
        self.camera_token = nn.Parameter(torch.randn(1, 2, 1, embed_dim))
        self.register_token = nn.Parameter(torch.randn(1, 2, num_register_tokens, embed_dim))
        self.patch_start_idx = 1 + num_register_tokens
        nn.init.normal_(self.camera_token, std=1e-6)
        nn.init.normal_(self.register_token, std=1e-6)

        self.register_buffer("_resnet_mean", torch.empty(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_resnet_std", torch.empty(1, 1, 3, 1, 1), persistent=False)
        self.reset_buffers()

    def reset_buffers(self) -> None:
        """(Re)fill the non-persistent normalisation constants, e.g. after a meta-device build."""
        device = self.camera_token.device
        if device.type == "meta":
            device = torch.device("cpu")
        self._resnet_mean = torch.tensor(IMAGENET_MEAN, device=device).view(1, 1, 3, 1, 1)
        self._resnet_std = torch.tensor(IMAGENET_STD, device=device).view(1, 1, 3, 1, 1)

    @property
    def out_dim(self) -> int:
        """Channel count of each output layer (frame and global tokens concatenated)."""
        return 2 * self.embed_dim

    def embed(self, images: Tensor) -> tuple[Tensor, Tensor | None]:
        """Normalise, patchify and prepend camera + register tokens.

        images [B, S, 3, H, W] in [0, 1] -> tokens [B*S, 1+R+P, C], positions [B*S, 1+R+P, 2] or None.
        """
        if images.ndim != 5:
            raise ValueError(f"Aggregator expects images [B, S, 3, H, W], got shape {tuple(images.shape)}")
        b, s, c_in, h, w = images.shape
        if c_in != 3:
            raise ValueError(f"Aggregator expects 3 input channels, got {c_in}")
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(f"Aggregator: image size {h}x{w} is not a multiple of patch_size {self.patch_size}")
        # Normalise in the input precision, then run in the weights' dtype (e.g. a bf16 model).
        mean = self._resnet_mean.to(images.device, images.dtype)
        std = self._resnet_std.to(images.device, images.dtype)
        x = ((images - mean) / std).reshape(b * s, c_in, h, w).to(self.camera_token.dtype)  # [B*S, 3, H, W]
        patch_tokens = self.patch_embed(x)  # [B*S, P, C]

        camera = first_vs_rest(self.camera_token, b, s).to(patch_tokens.dtype)  # [B*S, 1, C]
        register = first_vs_rest(self.register_token, b, s).to(patch_tokens.dtype)  # [B*S, R, C]
        tokens = torch.cat([camera, register, patch_tokens], dim=1)  # [B*S, 1+R+P, C]

        pos = None
        if self.rope is not None:
            pos = patch_positions(b * s, h // self.patch_size, w // self.patch_size, images.device)  # [B*S, P, 2]
            # Special tokens sit at position 0, so patch positions start at 1.
            special = torch.zeros(b * s, self.patch_start_idx, 2, device=images.device, dtype=pos.dtype)
            pos = torch.cat([special, pos + 1], dim=1)  # [B*S, 1+R+P, 2]
        return tokens, pos

    def _run(self, block: nn.Module, tokens: Tensor, pos: Tensor | None) -> Tensor:
        if self.use_checkpoint and torch.is_grad_enabled():
            return checkpoint(block, tokens, pos, use_reentrant=False)
        return block(tokens, pos=pos)

    def forward(self, images: Tensor, *, layers: Sequence[int] | None = None) -> tuple[list[Tensor], int]:
        """images [B, S, 3, H, W] in [0, 1] -> (per-layer tokens [B, S, P, 2C], patch_start_idx).

        `layers=None` returns all `depth` layers (the official output). Passing indices (negative
        allowed, e.g. `[-1]`) returns only those layers, in that order, and skips building the
        others, which saves memory when only the geometry features are wanted.
        """
        b, s = images.shape[:2]
        order = list(range(self.depth)) if layers is None else resolve_layer_indices(layers, self.depth)
        keep = set(order)
        tokens, pos = self.embed(images)
        _, p, c = tokens.shape
        pos_frame = pos  # [B*S, P, 2]
        pos_global = None if pos is None else pos.reshape(b, s * p, 2)  # [B, S*P, 2]

        outputs: dict[int, Tensor] = {}
        frame_idx = global_idx = layer = 0
        for _ in range(self.aa_block_num):
            inter: dict[str, list[Tensor]] = {}
            for attn_type in self.aa_order:
                inter[attn_type] = []
                if attn_type == "frame":
                    tokens = tokens.reshape(b * s, p, c)  # [B*S, P, C]
                    blocks, start, block_pos = self.frame_blocks, frame_idx, pos_frame
                    frame_idx += self.aa_block_size
                else:
                    tokens = tokens.reshape(b, s * p, c)  # [B, S*P, C]
                    blocks, start, block_pos = self.global_blocks, global_idx, pos_global
                    global_idx += self.aa_block_size
                for i in range(start, start + self.aa_block_size):
                    tokens = self._run(blocks[i], tokens, block_pos)
                    inter[attn_type].append(tokens.reshape(b, s, p, c))  # [B, S, P, C]
            for frame_out, global_out in zip(inter["frame"], inter["global"]):
                if layer in keep:
                    outputs[layer] = torch.cat([frame_out, global_out], dim=-1)  # [B, S, P, 2C]
                layer += 1
        return [outputs[i] for i in order], self.patch_start_idx


def resolve_layer_indices(layers: Sequence[int], depth: int) -> list[int]:
    """Normalise layer indices (negative from the end) and check their range."""
    out = []
    for i in layers:
        j = i + depth if i < 0 else i
        if not 0 <= j < depth:
            raise IndexError(f"Aggregator layer index {i} out of range for depth {depth}")
        out.append(j)
    return out
