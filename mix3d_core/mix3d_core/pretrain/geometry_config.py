"""`GeometryPretrainConfig`: everything one `mix3d pretrain-geometry` run needs.

Typed all the way down (`vggt: VGGTConfig`, `loss: LossWeights`), so `to_dict` / `from_dict` come
from the one converter (`mix3d_core.dataclass_dict`): a run's `pretrain_config.json` is
``cfg.to_dict()``, and ``GeometryPretrainConfig.from_dict(d, base=cfg)`` reads it back, nested
sections merged field by field onto `base` and an unknown or mistyped key named with its dotted
path (``loss.camera_weight``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from mix3d_core.dataclass_dict import DictConfig
from mix3d_core.models.vggt import VGGTConfig

from .geometry_data import RenderSpec
from .geometry_losses import LossWeights

# Train and held-out scenes never share a sim seed: seed s trains on episodes s*1e6 + [0, 5e5)
# and is evaluated on s*1e6 + 5e5 + [0, 5e5).
_SEED_STRIDE, _HELDOUT_OFFSET = 1_000_000, 500_000
_NUMBERS = ("lr", "weight_decay", "warmup_frac", "grad_clip", "action_noise", "max_depth", "object_sigma")
_POSITIVE_INTS = ("renders", "heldout", "steps", "batch_size", "log_every", "eval_batch_size",
                  "snapshots_per_episode", "snapshot_every", "dense_every")


@dataclass(frozen=True)
class GeometryPretrainConfig(DictConfig):
    """`tiny()` is the CPU default (the module doc of `mix3d_core.pretrain.geometry`)."""

    vggt: VGGTConfig = field(default_factory=VGGTConfig.tiny)
    renders: int = 256  # training samples (one sample = the S cameras of one scene instant)
    heldout: int = 32  # held-out samples, from other sim seeds
    steps: int = 1500
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup_frac: float = 0.05
    grad_clip: float = 1.0
    time_budget_min: float | None = None  # caps the training loop (renders and eval not counted)
    seed: int = 0
    cameras: tuple[str, ...] = ("primary", "wrist")  # frame order; the first is VGGT's reference
    tasks: tuple[str, ...] = ()  # empty = all sim tasks
    snapshots_per_episode: int = 4
    snapshot_every: int = 4
    action_noise: float = 0.3
    max_depth: float = 10.0
    loss: LossWeights = field(default_factory=LossWeights)
    log_every: int = 10
    eval_batch_size: int = 4
    png_samples: int = 3  # held-out samples drawn in depth_predictions.png; 0 = no PNG
    # object head targets (`object_targets`; its loss weights are loss.object / loss.object_mask)
    object_sigma: float = 1.0  # centre heatmap Gaussian sigma, in patches
    object_min_pixels: int = 4  # an object with fewer labelled pixels in a view is absent from it
    # "bf16": forward under CPU/CUDA bf16 autocast (losses in fp32). On CPUs with AMX (Sapphire
    # Rapids) a 224 px tiny-VGGT step is ~2.6x faster than fp32; weights and optimizer stay fp32.
    precision: str = "fp32"
    # The depth and point-map DPT heads run on every `dense_every`-th step only (1 = every step);
    # the aggregator, camera head and object head train on every step. At 224 px on one CPU
    # thread the two full-resolution heads and their losses are ~80% of a step (2.45 s; the
    # aggregator's forward is 0.12 s), while the policy reads only the aggregator's tokens: a
    # larger value buys several token-shaping (object) steps per dense-geometry step.
    dense_every: int = 1
    # start from this checkpoint (a `pretrain-geometry --out` directory: model.safetensors +
    # config.json, and object_head.* when present) instead of a random init; None = random
    init_from: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "tasks", tuple(self.tasks))
        # plain dicts go through from_dict, which converts and names every nested field
        for name, cls in (("vggt", VGGTConfig), ("loss", LossWeights)):
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"GeometryPretrainConfig.{name} must be a {cls.__name__}, got "
                                 f"{type(getattr(self, name)).__name__} (GeometryPretrainConfig.from_dict "
                                 "converts a plain dict)")
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"GeometryPretrainConfig.precision must be 'fp32' or 'bf16', got {self.precision!r}")
        for name in _NUMBERS:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"GeometryPretrainConfig.{name} must be a number, got {value!r}")
        for name in _POSITIVE_INTS:
            if not isinstance(getattr(self, name), int) or getattr(self, name) <= 0:
                raise ValueError(f"GeometryPretrainConfig.{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip <= 0:
            raise ValueError("GeometryPretrainConfig: lr and grad_clip must be > 0, weight_decay >= 0")
        if not 0 <= self.warmup_frac < 1:
            raise ValueError(f"GeometryPretrainConfig.warmup_frac must be in [0, 1), got {self.warmup_frac}")
        if self.time_budget_min is not None and (not isinstance(self.time_budget_min, (int, float))
                                                 or self.time_budget_min <= 0):
            raise ValueError(f"GeometryPretrainConfig.time_budget_min must be > 0 minutes, got {self.time_budget_min}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"GeometryPretrainConfig.seed must be >= 0, got {self.seed}")
        if self.object_sigma <= 0 or isinstance(self.object_min_pixels, bool) or \
                not isinstance(self.object_min_pixels, int) or self.object_min_pixels < 1:
            raise ValueError("GeometryPretrainConfig: object_sigma must be > 0 and object_min_pixels an int >= 1")
        if self.init_from is not None and not isinstance(self.init_from, str):
            raise ValueError(f"GeometryPretrainConfig.init_from must be a directory path, got {self.init_from!r}")
        if self.png_samples < 0:
            raise ValueError(f"GeometryPretrainConfig.png_samples must be >= 0, got {self.png_samples}")
        for name in ("renders", "heldout"):
            if math.ceil(getattr(self, name) / self.snapshots_per_episode) > _HELDOUT_OFFSET:
                raise ValueError(f"GeometryPretrainConfig.{name}: at most {_HELDOUT_OFFSET} episodes per split")
        self.render_spec("train")  # validates the render fields

    @classmethod
    def tiny(cls, **overrides) -> "GeometryPretrainConfig":
        """Tiny VGGT (`VGGTConfig.tiny()`, 224 px) on CPU, with the module doc's default recipe."""
        return cls(**overrides)

    @classmethod
    def full(cls, **overrides) -> "GeometryPretrainConfig":
        """VGGT-1B architecture at 518x518 (GPU; normally skipped in favour of the real weights)."""
        base = dict(vggt=VGGTConfig.full(), renders=20000, heldout=500, steps=100000, batch_size=8, lr=2e-4)
        return cls(**{**base, **overrides})

    @property
    def vggt_config(self) -> VGGTConfig:
        return self.vggt

    @property
    def primary_view(self) -> int:
        """Index in `cameras` of the view the object metrics are reported for."""
        return self.cameras.index("primary") if "primary" in self.cameras else 0

    def render_spec(self, split: str) -> RenderSpec:
        if split not in ("train", "heldout"):
            raise ValueError(f"split must be 'train' or 'heldout', got {split!r}")
        base = self.seed * _SEED_STRIDE + (_HELDOUT_OFFSET if split == "heldout" else 0)
        return RenderSpec(num=self.renders if split == "train" else self.heldout, seed_base=base,
                          img_size=self.vggt.img_size, cameras=self.cameras, tasks=self.tasks,
                          snapshots_per_episode=self.snapshots_per_episode,
                          snapshot_every=self.snapshot_every, action_noise=self.action_noise,
                          max_depth=self.max_depth)


__all__ = ["GeometryPretrainConfig"]
