"""VGGT camera head: iterative refinement of a 9-d pose encoding from each frame's camera token.

Key names as the official `vggt/heads/camera_head.py` (`trunk.N.*`, `token_norm`, `trunk_norm`,
`empty_pose_tokens`, `embed_pose`, `poseLN_modulation.1`, `pose_branch.fc1/fc2`).
Pose encoding "absT_quaR_FoV": [translation (3), quaternion xyzw (4), field of view h, w (2)].
"""
from __future__ import annotations

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from .head_act import activate_pose
from .layers import Block, Mlp

POSE_ENCODING_DIM = 9


class CameraHead(nn.Module):
    def __init__(
        self,
        dim_in: int = 2048,
        trunk_depth: int = 4,
        pose_encoding_type: str = "absT_quaR_FoV",
        num_heads: int = 16,
        mlp_ratio: float = 4.0,
        init_values: float = 0.01,
        trans_act: str = "linear",
        quat_act: str = "linear",
        fl_act: str = "relu",  # keeps the field of view positive
    ) -> None:
        super().__init__()
        if pose_encoding_type != "absT_quaR_FoV":
            raise ValueError(f"CameraHead: unsupported pose encoding {pose_encoding_type!r}")
        self.target_dim = POSE_ENCODING_DIM
        self.trans_act, self.quat_act, self.fl_act = trans_act, quat_act, fl_act
        self.trunk_depth = trunk_depth
        self.use_checkpoint = False

        self.trunk = nn.Sequential(
            *[
                Block(dim=dim_in, num_heads=num_heads, mlp_ratio=mlp_ratio, init_values=init_values)
                for _ in range(trunk_depth)
            ]
        )
        self.token_norm = nn.LayerNorm(dim_in)
        self.trunk_norm = nn.LayerNorm(dim_in)
        # Input of the first iteration, when no pose estimate exists yet.
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, self.target_dim))
        self.embed_pose = nn.Linear(self.target_dim, dim_in)
        # adaLN: the current pose estimate produces shift, scale and gate for the camera tokens.
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim_in, 3 * dim_in, bias=True))
        self.adaln_norm = nn.LayerNorm(dim_in, elementwise_affine=False, eps=1e-6)
        self.pose_branch = Mlp(in_features=dim_in, hidden_features=dim_in // 2, out_features=self.target_dim, drop=0)

    def forward(self, aggregated_tokens_list: list[Tensor], num_iterations: int = 4) -> list[Tensor]:
        """Last-layer tokens -> list (one per iteration) of activated pose encodings [B, S, 9]."""
        if num_iterations < 1:
            raise ValueError(f"CameraHead: num_iterations must be >= 1, got {num_iterations}")
        tokens = aggregated_tokens_list[-1]  # [B, S, P, 2C]
        pose_tokens = self.token_norm(tokens[:, :, 0])  # [B, S, 2C], the camera token
        return self._refine(pose_tokens, num_iterations)

    def _maybe_ckpt(self, fn: nn.Module, x: Tensor) -> Tensor:
        if self.use_checkpoint and torch.is_grad_enabled():
            return checkpoint(fn, x, use_reentrant=False)
        return fn(x)

    def _refine(self, pose_tokens: Tensor, num_iterations: int) -> list[Tensor]:
        b, s, _ = pose_tokens.shape
        pred = None
        preds: list[Tensor] = []
        for _ in range(num_iterations):
            if pred is None:
                module_input = self.embed_pose(self.empty_pose_tokens.expand(b, s, -1))  # [B, S, 2C]
            else:
                # no backprop through the previous iterations' estimates
                pred = pred.detach()
                module_input = self.embed_pose(pred)  # [B, S, 2C]
            shift, scale, gate = self.poseLN_modulation(module_input).chunk(3, dim=-1)  # 3 x [B, S, 2C]
            modulated = gate * (self.adaln_norm(pose_tokens) * (1 + scale) + shift) + pose_tokens  # [B, S, 2C]
            modulated = self.trunk_norm(self._maybe_ckpt(self.trunk, modulated))
            delta = self._maybe_ckpt(self.pose_branch, modulated)  # [B, S, 9]
            pred = delta if pred is None else pred + delta
            preds.append(activate_pose(pred, trans_act=self.trans_act, quat_act=self.quat_act, fl_act=self.fl_act))
        return preds
