"""Policy checkpoint = one directory (never pickle):

    config.json        PolicyConfig.to_dict() + {"format": "mix3d-policy", "version": 1}
    stats.json         action / state normalisation stats (Normalizer.state())
    model.safetensors  every policy tensor except the MLLM's own (VGGT aggregator, fusion, expert)
    mllm/              the MLLM wrapper's save_pretrained: HF weights (safetensors), its config,
                       tokenizer and image-processor files, so it reloads offline with
                       `MLLMEncoder.from_pretrained` (no duplicate copy of the MLLM weights)

Fusion schemes change the MLLM only through hooks that `attach` re-registers, so the MLLM files
stay a plain transformers checkpoint.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from .config import PolicyConfig

logger = logging.getLogger(__name__)

FORMAT = "mix3d-policy"
VERSION = 1
CONFIG_FILE, STATS_FILE, WEIGHTS_FILE, MLLM_DIR = "config.json", "stats.json", "model.safetensors", "mllm"
_MLLM_PREFIX = "mllm."


def save_policy(policy, path: str | Path) -> Path:
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    cfg = policy.config.to_dict() | {"format": FORMAT, "version": VERSION}
    (out / CONFIG_FILE).write_text(json.dumps(cfg, indent=2))
    (out / STATS_FILE).write_text(json.dumps(policy.normalizer_stats(), indent=2))
    state = {k: v.detach().contiguous().cpu() for k, v in policy.state_dict().items()
             if not k.startswith(_MLLM_PREFIX)}
    save_file(state, str(out / WEIGHTS_FILE), metadata={"format": FORMAT})
    policy.mllm.save_pretrained(out / MLLM_DIR)
    logger.info("saved policy (%d tensors + MLLM) to %s", len(state), out)
    return out


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"policy checkpoint '{path.parent}' has no {path.name} ({what})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"policy checkpoint file '{path}' is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"policy checkpoint file '{path}' must hold a JSON object")
    return data


def load_config(path: str | Path) -> PolicyConfig:
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"policy checkpoint directory '{root}' does not exist")
    raw = _read_json(root / CONFIG_FILE, "the policy config")
    fmt, ver = raw.pop("format", None), raw.pop("version", None)
    if fmt != FORMAT:
        raise ValueError(f"'{root / CONFIG_FILE}' is not a mix3d policy config (format={fmt!r})")
    if ver != VERSION:
        raise ValueError(f"'{root / CONFIG_FILE}' has version {ver}, this mix3d reads {VERSION}")
    try:
        check_config_fields(raw)
        return PolicyConfig.from_dict(raw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"invalid policy config in '{root / CONFIG_FILE}': {exc}") from exc


# JSON value types per annotation of PolicyConfig / ActionExpertConfig fields (postponed
# annotations are strings); fields not listed are checked by the configs themselves.
_JSON_TYPES = {"int": (int,), "float": (int, float), "bool": (bool,), "str": (str,),
               "int | None": (int, type(None)), "str | None": (str, type(None)),
               "tuple[str, ...]": (list, tuple), "dict[str, Any]": (dict,)}
# sections a saved checkpoint always has: without them a config silently means "defaults"
_REQUIRED = ("expert", "fusion", "vggt", "mllm", "camera_names", "action_names")


def check_config_fields(raw: dict) -> None:
    """Type-check a checkpoint's config dict field by field, naming the field: a wrong type used
    to surface deep inside the model as e.g. "'<' not supported between 'str' and 'int'"."""
    import dataclasses

    from mix3d_core.models.action_expert import ActionExpertConfig

    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise ValueError(f"config lacks the section(s) {missing} (a checkpoint saved by mix3d has them)")
    if not isinstance(raw["expert"], dict):
        raise ValueError(f'"expert" must be an object, got {raw["expert"]!r}')
    for cls, d, prefix in ((PolicyConfig, raw, ""), (ActionExpertConfig, raw["expert"], "expert.")):
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ValueError(f"unknown field(s) {[prefix + k for k in unknown]}")
        for name, value in d.items():
            want = _JSON_TYPES.get(str(fields[name]))
            if want is None:
                continue
            bad_bool = isinstance(value, bool) and bool not in want  # JSON true is not a number here
            if bad_bool or not isinstance(value, want):
                raise ValueError(f'"{prefix}{name}": expected {fields[name]}, got {json.dumps(value)}')


def load_policy(path: str | Path, map_location: str | torch.device = "cpu"):
    from mix3d_core.models.mllm import MLLMEncoder

    from .model import VLAPolicy

    root = Path(path)
    cfg = load_config(root)
    stats = _read_json(root / STATS_FILE, "normalisation stats")
    weights = root / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"policy checkpoint '{root}' has no {WEIGHTS_FILE}")
    if not (root / MLLM_DIR).is_dir():
        raise FileNotFoundError(f"policy checkpoint '{root}' has no {MLLM_DIR}/ directory (MLLM files)")
    mllm = MLLMEncoder.from_pretrained(root / MLLM_DIR)
    policy = VLAPolicy(cfg, mllm=mllm, load_backbone_weights=False)
    try:
        state = load_file(str(weights), device=str(map_location))
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise ValueError(f"cannot read '{weights}': {exc}") from exc
    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith(_MLLM_PREFIX)]
    if missing or unexpected:
        raise ValueError(
            f"'{weights}' does not match the policy config: missing {missing[:8]}, "
            f"unexpected {unexpected[:8]}"
        )
    policy.load_normalizer_stats(stats)
    return policy.to(map_location).eval()
