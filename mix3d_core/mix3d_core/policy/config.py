"""PolicyConfig: one frozen, validated dataclass for the whole VLA policy, with presets.

Presets:
- `tiny`: tiny VGGT + tiny Qwen3-VL + 4-block DiT, 2 views at 224x224, whole policy < 10 M
  parameters, trains and runs on CPU. VGGT weights from `vggt_path` (a geometry-pretrained tiny
  VGGT checkpoint) or random init with a warning when None.
- `full`: VGGT-1B (weights via `load_vggt(vggt_path)`) + Qwen3-VL-4B (`mllm_path`) + DiT as in
  the paper: GR00T-style 16 DiT blocks; pi-style one DiT block per selected MLLM layer.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from mix3d_core.fusion.base import FusionConfig
from mix3d_core.fusion.corruption import CORRUPTIONS
from mix3d_core.models.action_expert import ActionExpertConfig
from mix3d_core.models.mllm.config import MLLMConfig
from mix3d_core.models.token_positions import POSITION_CODES
from mix3d_core.models.vggt.vggt import VGGTConfig

from .normalization import MODES

STYLES = ("groot", "pi")
DEFAULT_ACTION_NAMES = ("ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw", "gripper")
DEFAULT_CAMERAS = ("primary", "wrist")


@dataclass(frozen=True)
class PolicyConfig:
    """fusion: registered scheme name (`mix3d_core.fusion.list_fusions()`).
    style: `groot` (expert attends the last MLLM layer) or `pi` (DiT block i attends the i-th of
        the last `expert.num_layers` MLLM layers).
    sparse_k: pi-style sparse fusion depth (layers skipped between fused layers; 0 = all fused).
    vggt: `VGGTConfig.to_dict()` of the VGGT (`mix3d_core.models.vggt`); vggt_path: its weights
        (loaded with `load_vggt`; only the aggregator is kept).
    mllm: `MLLMConfig.to_dict()` of the MLLM (`mix3d_core.models.mllm`); its `model_dir` is a
        local transformers model dir, None = build the (tiny) model in code.
    vggt_trainable: fine-tune VGGT (paper ablation (a)); default frozen and in eval mode.
    geo_corruption: inference-time VGGT corruption (`none`, `zero`, `noise`; ablation (b)).
    norm_mode: state/action normalisation (`mean_std` or `min_max`, see policy.normalization).
    geo_position: position code added to the VGGT tokens before fusion (`none`, or `sincos`:
        fixed 2D sin-cos of patch row / column + a learned view embedding; see
        `mix3d_core.models.token_positions` for why the tiny VGGT needs it and VGGT-1B does not).
        The field's default is `none` so checkpoints saved before it existed load unchanged.
    """

    expert: ActionExpertConfig = field(default_factory=ActionExpertConfig.tiny)
    fusion: str = "gated"
    style: str = "groot"
    sparse_k: int = 0
    fusion_heads: int = 4
    align_weight: float = 0.5
    fusion_layer_index: int | None = None
    vggt: dict[str, Any] = field(default_factory=lambda: VGGTConfig.tiny().to_dict())
    vggt_path: str | None = None
    vggt_trainable: bool = False
    mllm: dict[str, Any] = field(default_factory=lambda: MLLMConfig.tiny().to_dict())
    camera_names: tuple[str, ...] = DEFAULT_CAMERAS
    image_size: int = 112
    action_names: tuple[str, ...] = DEFAULT_ACTION_NAMES
    control_dt: float = 0.2
    geo_corruption: str = "none"
    norm_mode: str = "mean_std"
    geo_position: str = "none"
    preset: str = "custom"

    def __post_init__(self) -> None:
        from mix3d_core.fusion import list_fusions

        if self.fusion not in list_fusions():
            raise ValueError(f"PolicyConfig.fusion '{self.fusion}' unknown; registered: {list_fusions()}")
        if self.style not in STYLES:
            raise ValueError(f"PolicyConfig.style must be one of {STYLES}, got '{self.style}'")
        if self.geo_corruption not in CORRUPTIONS:
            raise ValueError(f"PolicyConfig.geo_corruption must be one of {CORRUPTIONS}, got '{self.geo_corruption}'")
        if self.geo_position not in POSITION_CODES:
            raise ValueError(f"PolicyConfig.geo_position must be one of {POSITION_CODES}, got '{self.geo_position}'")
        if self.norm_mode not in MODES:
            raise ValueError(f"PolicyConfig.norm_mode must be one of {MODES}, got '{self.norm_mode}'")
        if self.sparse_k < 0:
            raise ValueError(f"PolicyConfig.sparse_k must be >= 0, got {self.sparse_k}")
        if not self.camera_names or len(set(self.camera_names)) != len(self.camera_names):
            raise ValueError(f"PolicyConfig.camera_names must be non-empty and unique, got {self.camera_names}")
        if self.image_size < 14:
            raise ValueError(f"PolicyConfig.image_size must be >= 14, got {self.image_size}")
        if len(self.action_names) != self.expert.action_dim:
            raise ValueError(
                f"PolicyConfig.action_names has {len(self.action_names)} names but expert.action_dim "
                f"is {self.expert.action_dim}"
            )
        if self.control_dt <= 0:
            raise ValueError(f"PolicyConfig.control_dt must be > 0, got {self.control_dt}")
        # the backbone configs validate themselves; store their canonical dict form
        object.__setattr__(self, "vggt", VGGTConfig.from_dict(self.vggt).to_dict())
        object.__setattr__(self, "mllm", MLLMConfig.from_dict(self.mllm).to_dict())
        # frozen dataclass: normalise list inputs (e.g. from JSON) to tuples once
        object.__setattr__(self, "camera_names", tuple(self.camera_names))
        object.__setattr__(self, "action_names", tuple(self.action_names))

    @property
    def num_views(self) -> int:
        return len(self.camera_names)

    @property
    def cond_layers(self) -> int:
        """MLLM layers the expert conditions on (1 for GR00T-style)."""
        return self.expert.num_layers if self.style == "pi" else 1

    def fusion_config(self, d_model: int, d_vggt: int, max_geo_tokens: int) -> FusionConfig:
        return FusionConfig(
            d_model=d_model, d_vggt=d_vggt, num_layers=self.cond_layers, sparse_k=self.sparse_k,
            num_heads=self.fusion_heads, layer_index=self.fusion_layer_index,
            align_weight=self.align_weight, max_geo_tokens=max_geo_tokens,
        )

    def replace(self, **kw: Any) -> "PolicyConfig":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["camera_names"] = list(self.camera_names)
        d["action_names"] = list(self.action_names)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"PolicyConfig: unknown keys {sorted(unknown)}")
        d = dict(d)
        if "expert" in d:
            d["expert"] = ActionExpertConfig(**d["expert"])
        for k in ("camera_names", "action_names"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)

    # ---- presets ---------------------------------------------------------------------------
    @classmethod
    def tiny(cls, **kw: Any) -> "PolicyConfig":
        """expert_kw: overrides of ActionExpertConfig.tiny (e.g. horizon, num_layers)."""
        style = kw.get("style", "groot")
        expert_kw = {"num_layers": 4 if style == "groot" else 2}
        expert_kw.update(kw.pop("expert_kw", {}))
        if kw.get("fusion") == "ae_fusion":
            expert_kw.setdefault("extra_cross_attn", True)
        base = dict(
            expert=ActionExpertConfig.tiny(**expert_kw), vggt=VGGTConfig.tiny().to_dict(),
            mllm=MLLMConfig.tiny().to_dict(), image_size=224, geo_position="sincos", preset="tiny",
        )
        base.update(kw)
        return cls(**base)

    @classmethod
    def full(cls, mllm_dir: str = "models/Qwen3-VL-4B-Instruct", **kw: Any) -> "PolicyConfig":
        """The paper's setup. GR00T-style: 16 DiT blocks on the last Qwen3-VL-4B layer. pi-style:
        one DiT block per selected MLLM layer (default: the last 16 of Qwen3-VL-4B's 36)."""
        expert_kw = {"num_layers": 16}
        expert_kw.update(kw.pop("expert_kw", {}))
        if kw.get("fusion") == "ae_fusion":
            expert_kw.setdefault("extra_cross_attn", True)
        base = dict(
            expert=ActionExpertConfig.full(**expert_kw), vggt=VGGTConfig.full().to_dict(),
            mllm=MLLMConfig.full(model_dir=mllm_dir).to_dict(), image_size=518, preset="full",
        )
        base.update(kw)
        return cls(**base)


PRESETS = {"tiny": PolicyConfig.tiny, "full": PolicyConfig.full}


def preset(name: str, **kw: Any) -> PolicyConfig:
    if name not in PRESETS:
        raise KeyError(f"unknown policy preset '{name}'; choose from {sorted(PRESETS)}")
    return PRESETS[name](**kw)
