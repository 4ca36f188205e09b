"""VLAPolicy: VGGT (frozen) + MLLM + fusion scheme + DiT flow-matching action expert.

The graph splits in three stages so ROS nodes can run them apart (DESIGN.md section 4):

    geo  = policy.geometry(images)                     # geometry_node (None if not needed)
    cond = policy.encode(obs, geo=geo)                 # encoder_node: MLLM + fusion, once per obs
    act  = policy.denoise(cond, state, noise, steps)   # action_node: the DiT steps reuse cond

`sample_actions(obs)` runs all three. Actions and states are normalised inside the policy with
stats stored in the checkpoint; every public method takes and returns raw units.
"""
from __future__ import annotations

import logging
from typing import Any

import torch
from torch import Tensor, nn

from mix3d_core.fusion import Conditioning, FusionScheme, build_fusion, corrupt_geometry
from mix3d_core.models.action_expert import ActionExpert

from .backbones import GeometryEncoder, build_mllm
from .config import PolicyConfig
from .normalization import Normalizer

logger = logging.getLogger(__name__)


class VLAPolicy(nn.Module):
    """`vggt` / `mllm` may be passed in (e.g. already-loaded backbones to share); by default they
    are built from the config."""

    def __init__(self, config: PolicyConfig, *, vggt: GeometryEncoder | None = None,
                 mllm: nn.Module | None = None, load_backbone_weights: bool = True) -> None:
        super().__init__()
        self.config = config
        self.mllm = mllm if mllm is not None else build_mllm(config)
        d_model = self.mllm.hidden_size
        if config.expert.cond_dim != d_model:
            raise ValueError(
                f"PolicyConfig.expert.cond_dim ({config.expert.cond_dim}) must equal the MLLM "
                f"hidden size ({d_model})"
            )
        n_mllm = self.mllm.num_hidden_layers
        if config.cond_layers > n_mllm:
            raise ValueError(
                f"pi-style expert has {config.cond_layers} blocks but the MLLM has only {n_mllm} layers"
            )
        self.vggt = vggt if vggt is not None else GeometryEncoder.from_config(config, load_backbone_weights)
        max_tokens = config.num_views * self.vggt.tokens_per_view(config.image_size)
        self.fusion: FusionScheme = build_fusion(
            config.fusion, config.fusion_config(d_model, self.vggt.out_dim, max_tokens)
        )
        if self.fusion.uses_extra_context and not config.expert.extra_cross_attn:
            raise ValueError(
                f"fusion '{config.fusion}' feeds a second context: set expert.extra_cross_attn=True"
            )
        self.expert = ActionExpert(config.expert)
        self.action_norm = Normalizer(config.expert.action_dim, config.norm_mode)
        self.state_norm = Normalizer(config.expert.state_dim, config.norm_mode)
        self.geo_corruption = config.geo_corruption
        self.last_losses: dict[str, float] = {}
        self.fusion.attach(self.mllm)
        self._apply_vggt_freeze()

    # ---- VGGT freezing ----------------------------------------------------------------------
    def _apply_vggt_freeze(self) -> None:
        if not self.config.vggt_trainable:
            self.vggt.requires_grad_(False)
            self.vggt.eval()

    def train(self, mode: bool = True) -> "VLAPolicy":
        super().train(mode)
        if not self.config.vggt_trainable:
            self.vggt.eval()  # frozen VGGT keeps its inference behaviour (dropout, norms) always
        return self

    # ---- normalisation ----------------------------------------------------------------------
    def fit_normalizers(self, actions: Tensor, states: Tensor, action_mask: Tensor | None = None) -> None:
        """Set stats from training data: actions [N, T, d_a] (+ mask [N, T]), states [N, d_s]."""
        self.action_norm.fit(actions, action_mask)
        self.state_norm.fit(states)

    def normalizer_stats(self) -> dict[str, Any]:
        return {"action": self.action_norm.state(), "state": self.state_norm.state()}

    def load_normalizer_stats(self, stats: dict[str, Any]) -> None:
        for key in ("action", "state"):
            if key not in stats:
                raise ValueError(f"normalisation stats miss the '{key}' entry")
        self.action_norm.load_state(stats["action"], "action")
        self.state_norm.load_state(stats["state"], "state")

    # ---- stages -----------------------------------------------------------------------------
    @property
    def device(self) -> torch.device:
        return next(self.expert.parameters()).device

    def _check_obs(self, obs: dict[str, Any]) -> None:
        for key in ("images", "instruction", "state"):
            if key not in obs:
                raise KeyError(f"observation is missing '{key}' (has {sorted(obs)})")
        imgs = obs["images"]
        if imgs.dim() != 5 or imgs.shape[1] != self.config.num_views or imgs.shape[2] != 3:
            raise ValueError(
                f"obs['images'] must be [B, {self.config.num_views}, 3, H, W] (views "
                f"{self.config.camera_names}), got {tuple(imgs.shape)}"
            )
        if len(obs["instruction"]) != imgs.shape[0]:
            raise ValueError(
                f"obs['instruction'] has {len(obs['instruction'])} entries for batch {imgs.shape[0]}"
            )

    def needs_geometry(self) -> bool:
        if self.training:
            return self.fusion.needs_vggt_at_training
        return self.fusion.needs_vggt_at_inference

    def geometry(self, images: Tensor) -> Tensor | None:
        """VGGT features [B, V*P, 2C] of images [B, V, 3, H, W] in [0, 1] (None if unused)."""
        if not self.needs_geometry():
            return None
        if self.config.vggt_trainable and torch.is_grad_enabled():
            return self.vggt(images)
        with torch.no_grad():
            return self.vggt(images)

    def _condition(self, obs: dict[str, Any], geo: Tensor | None) -> Conditioning:
        self.fusion.begin(geo)
        out = self.mllm.encode(obs["images"], list(obs["instruction"]), num_layers=self.config.cond_layers)
        return self.fusion.fuse(out, geo)

    @torch.no_grad()
    def encode(self, obs: dict[str, Any], geo: Tensor | None = None) -> Conditioning:
        """Conditioning for one observation batch (inference); `geo` from `geometry()` if the
        caller already has it. Applies the configured geometry corruption (ablation)."""
        self._check_obs(obs)
        if geo is None:
            geo = self.geometry(obs["images"])
        if geo is not None and self.geo_corruption != "none":
            geo = corrupt_geometry(geo, self.geo_corruption)
        return self._condition(obs, geo)

    @torch.no_grad()
    def denoise(self, cond: Conditioning, state: Tensor, noise: Tensor | None = None,
                num_steps: int | None = None) -> Tensor:
        """Euler flow integration from noise, reusing `cond` every step -> raw actions [B, T, d_a]."""
        c = self.config.expert
        b = state.shape[0]
        if cond.batch_size != b:
            raise ValueError(f"conditioning batch {cond.batch_size} != state batch {b}")
        if noise is None:
            noise = torch.randn(b, c.horizon, c.action_dim, device=state.device)
        elif noise.shape != (b, c.horizon, c.action_dim):
            raise ValueError(f"noise must be [{b}, {c.horizon}, {c.action_dim}], got {tuple(noise.shape)}")
        s = self.state_norm.normalize(state.float())
        a = self.expert.sample(s, cond, noise.to(s.dtype), num_steps)
        return self.action_norm.unnormalize(a)  # [B, T, d_a]

    def sample_actions(self, obs: dict[str, Any], *, num_steps: int | None = None,
                       noise: Tensor | None = None) -> Tensor:
        return self.denoise(self.encode(obs), obs["state"], noise, num_steps)

    # ---- training ---------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, Any], *, noise: Tensor | None = None,
                     tau: Tensor | None = None) -> Tensor:
        """Flow-matching action loss + the scheme's weighted aux losses (scalar). The parts are
        in `self.last_losses` ({"action", <aux names>, "total"}). `noise` [B, T, d_a] / `tau` [B]
        fix the flow sample (default: fresh N(0, I) noise and tau ~ Beta)."""
        self._check_obs(batch)
        for key in ("actions",):
            if key not in batch:
                raise KeyError(f"training batch is missing '{key}'")
        cond = self._condition(batch, self.geometry(batch["images"]))
        actions = self.action_norm.normalize(batch["actions"].float())
        state = self.state_norm.normalize(batch["state"].float())
        action_loss = self.expert.loss(actions, state, cond, batch.get("action_mask"), noise=noise, tau=tau)
        total = action_loss
        parts = {"action": float(action_loss.detach())}
        weights = self.fusion.aux_weights()
        for name, value in self.fusion.aux_losses().items():
            total = total + weights.get(name, 0.0) * value
            parts[name] = float(value.detach())
        parts["total"] = float(total.detach())
        self.last_losses = parts
        return total

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    # ---- checkpoints ------------------------------------------------------------------------
    def save_pretrained(self, path: str) -> None:
        from .checkpoint import save_policy

        save_policy(self, path)

    @classmethod
    def from_pretrained(cls, path: str, map_location: str | torch.device = "cpu") -> "VLAPolicy":
        from .checkpoint import load_policy

        return load_policy(path, map_location)
