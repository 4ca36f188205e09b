"""Training configuration: one frozen dataclass, YAML/JSON files, and ``key=value`` overrides.

Precedence (lowest first): the dataclass defaults, the preset file ``configs/train_<preset>.yaml``,
a user file (``--config``), then ``--set key=value`` overrides and the dedicated CLI flags. Every
layer goes through :func:`apply_overrides`, so an unknown key or a value of the wrong type is an
error that names the key (and the file it came from) instead of being silently dropped.

``policy`` is a typed PolicyConfig (``--set policy.mllm.model_dir=...``); the layers collect its
dotted keys and `train.policy_overrides` builds it from the policy preset after the last layer.
Values convert through the one generic converter (`mix3d_core.dataclass_dict`).
"""
from __future__ import annotations

import dataclasses
import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from mix3d_core.dataclass_dict import ConfigFieldError, DictConfig, convert, field_hints, type_name
from mix3d_core.policy.config import PolicyConfig
from mix3d_core.train.policy_overrides import (LEGACY_KEYS, PolicyOverrideError, build_policy_config,
                                               flatten, legacy_value)

CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"
PRECISIONS = ("auto", "bf16", "fp32")
DISTRIBUTED = ("auto", "none", "ddp", "deepspeed")


class ConfigError(ValueError):
    """A bad training-config key or value; the message names it."""


@dataclass(frozen=True)
class TrainConfig(DictConfig):
    # what to train
    preset: str = "tiny"                  # training + policy preset (configs/train_<preset>.yaml)
    data: tuple[str, ...] = ()            # episode-bag folders (or single bags); one path or a list,
                                          # so collections recorded apart train together
    out: str = ""                         # checkpoint directory
    # the policy: fusion scheme (policy.fusion), frozen VGGT weights (policy.vggt_path, e.g. from
    # `mix3d pretrain-geometry`), backbones (policy.mllm.*, policy.vggt.*), expert (policy.expert.*)
    policy: PolicyConfig = field(default_factory=PolicyConfig.tiny)
    # optimisation (paper section 5: AdamW, MLLM 1e-5, expert + fusion 1e-4, warm-up + cosine)
    batch_size: int = 8                   # per process; global batch = batch_size x world size
    max_steps: int = 200
    schedule_steps: int = 0               # LR-schedule horizon; 0 = max_steps (set it to stop early
                                          # with --max-steps and resume later on the same schedule)
    time_budget_min: float = 0.0          # 0 = no wall-clock limit
    lr_mllm: float = 1e-5
    lr_expert: float = 1e-4               # action expert + fusion + any other trainable part
    weight_decay: float = 0.01
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    warmup_steps: int = 20
    min_lr_ratio: float = 0.1             # cosine decays to this fraction of the peak LR
    grad_clip: float = 1.0                # max global grad norm; 0 = off
    precision: str = "auto"               # auto = bf16 autocast on CUDA with bf16, else fp32
    # bookkeeping
    seed: int = 0
    init_from: str = ""                   # warm start: a policy checkpoint whose weights a fresh run
                                          # begins with (train/warm_start.py); --resume ignores it
    val_fraction: float = 0.2             # fraction of episodes held out (split by episode)
    val_every: int = 25                   # steps between validation passes
    val_batches: int = 4                  # batches per validation pass (0 = whole split)
    log_every: int = 5
    save_every: int = 100                 # steps between checkpoints (always at the end too)
    # input pipeline
    num_workers: int = 2
    prefetch_factor: int = 4
    # frozen features (docs/training.md, "Frozen-feature cache")
    freeze_mllm: bool = False             # GR00T N1.5-style frozen VLM: MLLM weights fixed, eval mode
    feature_cache: bool = False           # read VGGT tokens (and the MLLM states if freeze_mllm)
                                          # from <data>/.mix3d_features, building missing shards
    rebuild_feature_cache: bool = False   # recompute this policy's cache; without it a cache of
                                          # another VGGT / MLLM / preprocessing hash is refused
    # multi-process
    distributed: str = "auto"             # auto = DDP iff launched by torchrun with WORLD_SIZE > 1
    deepspeed_config: str = ""            # ZeRO-2 JSON (docs/deepspeed_zero2.json)
    ddp_find_unused: bool = True          # some fusion schemes leave parameters unused per step

    def __post_init__(self) -> None:
        if not isinstance(self.policy, PolicyConfig):
            raise ConfigError(f"train config: policy must be a PolicyConfig, got {type(self.policy).__name__}")
        if self.policy.preset not in (self.preset, "custom"):
            raise ConfigError(f"train config: preset {self.preset!r} with a {self.policy.preset!r} policy")
        positive = ("batch_size", "max_steps", "val_every", "log_every", "save_every")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"train config: {name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr_mllm", "lr_expert", "eps"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"train config: {name} must be > 0, got {getattr(self, name)}")
        for name in ("weight_decay", "grad_clip", "time_budget_min", "warmup_steps", "schedule_steps",
                     "val_batches", "num_workers", "seed"):
            if getattr(self, name) < 0:
                raise ConfigError(f"train config: {name} must be >= 0, got {getattr(self, name)}")
        if self.prefetch_factor < 1:
            raise ConfigError(f"train config: prefetch_factor must be >= 1, got {self.prefetch_factor}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ConfigError(f"train config: min_lr_ratio must be in [0, 1], got {self.min_lr_ratio}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"train config: val_fraction must be in [0, 1), got {self.val_fraction}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigError(f"train config: betas must be two numbers in [0, 1), got {self.betas}")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"train config: precision must be one of {PRECISIONS}, got {self.precision!r}")
        if self.distributed not in DISTRIBUTED:
            raise ConfigError(
                f"train config: distributed must be one of {DISTRIBUTED}, got {self.distributed!r}")
        if self.rebuild_feature_cache and not self.feature_cache:
            raise ConfigError("train config: rebuild_feature_cache=true needs feature_cache=true")
        if self.distributed == "deepspeed" and not self.deepspeed_config:
            raise ConfigError("train config: distributed=deepspeed needs deepspeed_config (a JSON path)")

    @classmethod
    def tiny(cls, **overrides: Any) -> "TrainConfig":
        return load_config("tiny", overrides=overrides)

    @classmethod
    def full(cls, **overrides: Any) -> "TrainConfig":
        return load_config("full", overrides=overrides)

    @property
    def fusion(self) -> str:
        """The policy's fusion scheme (it lives in `policy.fusion`)."""
        return self.policy.fusion


def _type_hints() -> dict[str, Any]:
    return field_hints(TrainConfig)


def _coerce(key: str, value: Any, hint: Any, source: str) -> Any:
    """`value` as the field's type, or a ConfigError naming key, value and source."""
    try:
        return convert(value, hint, key, lenient=True)
    except ConfigFieldError:
        expect = "path or list of paths" if hint == tuple[str, ...] else type_name(hint)
        raise ConfigError(f"{source}: {key}={value!r} is not a valid {expect}") from None


def apply_overrides(base: dict[str, Any], overrides: dict[str, Any], source: str) -> dict[str, Any]:
    """Merge `overrides` into `base` (both plain dicts of TrainConfig fields) with checking.

    ``policy`` holds the flat dotted policy keys collected so far (``policy.a.b`` keys, a
    ``policy:`` mapping of a file, and the pre-typed-policy keys of `policy_overrides.LEGACY_KEYS`);
    `load_config` turns them into the PolicyConfig after the last layer.
    """
    hints = _type_hints()
    out = dict(base)
    for key, value in overrides.items():
        policy_kw: dict[str, Any] = {}
        if key.startswith("policy.") and len(key) > len("policy."):
            policy_kw = flatten({key[len("policy."):]: value})
        elif key == "policy":
            if isinstance(value, PolicyConfig):
                value = value.to_dict()
            if not isinstance(value, dict):
                raise ConfigError(f"{source}: policy={value!r} is not a valid mapping")
            policy_kw = flatten(value)
        elif key in LEGACY_KEYS:
            policy_key, value = legacy_value(key, value)
            policy_kw = {policy_key: value}
        if policy_kw:
            out["policy"] = {**out.get("policy", {}), **policy_kw}
            continue
        if key not in hints:
            close = difflib.get_close_matches(key, list(hints), n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ConfigError(f"{source}: unknown train config key {key!r}{hint}")
        out[key] = _coerce(key, value, hints[key], source)
    return out


def parse_set(items: list[str] | None) -> dict[str, Any]:
    """``["lr_mllm=3e-4", "betas=[0.9,0.99]"]`` -> dict; values are parsed as YAML scalars."""
    result: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected key=value")
        try:
            result[key.strip()] = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {item!r}: value is not valid YAML ({exc})") from None
    return result


def read_config_file(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    text = path.read_text()
    try:
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except (json.JSONDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"config file {path}: cannot parse ({exc})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path}: top level must be a mapping, got {type(data).__name__}")
    return data


def preset_path(preset: str) -> Path:
    return CONFIG_DIR / f"train_{preset}.yaml"


def load_config(preset: str = "tiny", *, files: list[str | Path] = (),
                overrides: dict[str, Any] | None = None,
                overrides_source: str = "override") -> TrainConfig:
    """Defaults <- preset file <- user files <- overrides, each layer validated by key."""
    ppath = preset_path(preset)
    if not ppath.is_file():
        known = sorted(p.stem.removeprefix("train_") for p in CONFIG_DIR.glob("train_*.yaml"))
        raise ConfigError(f"unknown training preset {preset!r} (known: {', '.join(known)})")
    fields = {f.name: getattr(TrainConfig, f.name) for f in dataclasses.fields(TrainConfig)
              if f.default is not dataclasses.MISSING}
    fields["policy"] = {}
    merged = apply_overrides(fields, {"preset": preset, **read_config_file(ppath)}, str(ppath))
    for f in files:
        merged = apply_overrides(merged, read_config_file(f), str(f))
    merged = apply_overrides(merged, dict(overrides or {}), overrides_source)
    try:
        merged["policy"] = build_policy_config(merged["preset"], merged["policy"])
    except PolicyOverrideError as exc:
        raise ConfigError(f"{overrides_source if overrides else 'train config'}: {exc}") from None
    return TrainConfig(**merged)


def save_config(cfg: TrainConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(cfg.to_dict(), sort_keys=False))


__all__ = ["TrainConfig", "ConfigError", "load_config", "parse_set", "apply_overrides",
           "read_config_file", "save_config", "CONFIG_DIR"]
