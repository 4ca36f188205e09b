"""Policy checkpoint = one directory (never pickle):

    config.json        PolicyConfig.to_dict() + {"format": "mix3d-policy", "version": 1}
    stats.json         action / state normalisation stats (Normalizer.state())
    model.safetensors  every policy tensor except the MLLM's own (VGGT aggregator, fusion, expert)
    training.json      (training checkpoints only) data provenance and step: `read_training_info`
    mllm/              the MLLM wrapper's save_pretrained: HF weights (safetensors), its config,
                       tokenizer and image-processor files, so it reloads offline with
                       `MLLMEncoder.from_pretrained` (no duplicate copy of the MLLM weights)

Fusion schemes change the MLLM only through hooks that `attach` re-registers, so the MLLM files
stay a plain transformers checkpoint.

A stage of the split graph loads only its parts (`parts.py`): it reads only their tensors, and
without the MLLM it reads the MLLM's width from `mllm/config.json` (`read_mllm_dims`).

This module is the only place that validates a checkpoint directory and reads its files; it
never imports the model (`VLAPolicy.from_pretrained` passes its class in), so the two do not
import each other.
"""
from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from mix3d_core.contract import Embodiment, legacy_embodiment
from mix3d_core.dataclass_dict import from_dict, read_json_object

from .config import PolicyConfig
from .parts import PARTS, MLLMDims, check_parts, part_of

logger = logging.getLogger(__name__)

FORMAT = "mix3d-policy"
VERSION = 1
CONFIG_FILE, STATS_FILE, WEIGHTS_FILE, MLLM_DIR = "config.json", "stats.json", "model.safetensors", "mllm"
TRAINING_FILE = "training.json"  # data provenance + step; written with every training checkpoint
_MLLM_PREFIX = "mllm."


def save_policy(policy, path: str | Path) -> Path:
    """Write `policy` (a VLAPolicy) as a checkpoint directory."""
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
    return read_json_object(path, "policy checkpoint file")


def _checkpoint_dir(path: str | Path) -> Path:
    root = Path(path)
    if not root.is_dir():
        raise FileNotFoundError(f"policy checkpoint directory '{root}' does not exist")
    return root


# sections a saved checkpoint always has: without them a config silently means "defaults"
_REQUIRED = ("expert", "fusion", "vggt", "mllm", "camera_names", "action_names")


def load_config(path: str | Path) -> PolicyConfig:
    """The PolicyConfig of a checkpoint directory. Every field is type-checked by the generic
    converter (strictly: the file was written by `save_policy`), naming the field on error."""
    root = _checkpoint_dir(path)
    raw = _read_json(root / CONFIG_FILE, "the policy config")
    fmt, ver = raw.pop("format", None), raw.pop("version", None)
    if fmt != FORMAT:
        raise ValueError(f"'{root / CONFIG_FILE}' is not a mix3d policy config (format={fmt!r})")
    if ver != VERSION:
        raise ValueError(f"'{root / CONFIG_FILE}' has version {ver}, this mix3d reads {VERSION}")
    try:
        missing = [k for k in _REQUIRED if k not in raw]
        if missing:
            raise ValueError(f"config lacks the section(s) {missing} (a checkpoint saved by mix3d has them)")
        if "embodiment" not in raw:  # saved before checkpoints carried it: the WidowX, same behaviour
            raw["embodiment"] = legacy_embodiment(raw["action_names"], raw["camera_names"]).to_dict()
        return from_dict(PolicyConfig, raw)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"invalid policy config in '{root / CONFIG_FILE}': {exc}") from exc


def embodiment_of_checkpoint(path: str | Path) -> Embodiment:
    """The robot a checkpoint directory's policy is for (its config's embodiment; the WidowX for a
    checkpoint saved before checkpoints carried one), read from config.json alone: a node checks
    it against its data before it loads any weights."""
    return load_config(path).embodiment


def set_sampling(path: str | Path, *, num_steps: int | None = None, noise_scale: float | None = None,
                 execute_steps: int | None = None) -> dict[str, tuple[Any, Any]]:
    """Set a checkpoint's default flow-sampling settings (`expert.num_inference_steps`,
    `expert.noise_scale`) and open-loop execution (`expert.execute_steps`, the k of T actions run
    before re-planning) in its config.json; the weights are not touched. The new config is
    validated before the file is replaced (atomically), so a bad value changes nothing. Returns
    {field: (old, new)}."""
    import dataclasses

    root = _checkpoint_dir(path)
    changes: dict[str, Any] = {}
    if num_steps is not None:
        changes["num_inference_steps"] = int(num_steps)
    if noise_scale is not None:
        changes["noise_scale"] = float(noise_scale)
    if execute_steps is not None:
        changes["execute_steps"] = int(execute_steps)
    if not changes:
        raise ValueError("nothing to set: give num_steps, noise_scale and/or execute_steps")
    cfg = load_config(root)
    new = dataclasses.replace(cfg, expert=dataclasses.replace(cfg.expert, **changes))  # validates
    tmp = root / (CONFIG_FILE + ".tmp")
    tmp.write_text(json.dumps(new.to_dict() | {"format": FORMAT, "version": VERSION}, indent=2))
    tmp.replace(root / CONFIG_FILE)
    return {k: (getattr(cfg.expert, k), v) for k, v in changes.items()}


def read_training_info(path: str | Path) -> dict[str, Any] | None:
    """`training.json` of a checkpoint (data provenance + step, written by the trainer), or None
    for a checkpoint saved outside training. The one reader of that file."""
    meta = _checkpoint_dir(path) / TRAINING_FILE
    return _read_json(meta, "training provenance") if meta.is_file() else None


def training_data_seeds(path: str | Path) -> list[int] | None:
    """Episode seeds the checkpoint was trained on (evaluation checks its seeds are held out)."""
    info = read_training_info(path)
    return None if info is None else info.get("data_seeds")


def write_training_info(directory: str | Path, info: dict[str, Any]) -> None:
    (Path(directory) / TRAINING_FILE).write_text(json.dumps(info, indent=2))


def _weights_file(root: Path) -> Path:
    weights = root / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"policy checkpoint '{root}' has no {WEIGHTS_FILE}")
    return weights


def _checked_weights(root: Path) -> Path:
    weights = _weights_file(root)
    if not (root / MLLM_DIR).is_dir():
        raise FileNotFoundError(f"policy checkpoint '{root}' has no {MLLM_DIR}/ directory (MLLM files)")
    return weights


def read_mllm_dims(path: str | Path) -> MLLMDims:
    """The MLLM's width and depth from its saved transformers config (`mllm/config.json`), the
    values the loaded model would report, read as JSON: a stage without the MLLM imports no
    transformers to learn them."""
    cfg_file = _checkpoint_dir(path) / MLLM_DIR / "config.json"
    raw = _read_json(cfg_file, "the MLLM's transformers config")
    # Qwen-VL configs nest the decoder's dims in text_config; older saves had them at top level
    text = raw.get("text_config") if isinstance(raw.get("text_config"), dict) else {}
    try:
        return MLLMDims(*(int(text.get(k, raw.get(k))) for k in ("hidden_size", "num_hidden_layers")))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"'{cfg_file}' names no integer text hidden_size / num_hidden_layers") from exc


def _read_weights(weights: Path, keep: Callable[[str], bool], device: str) -> dict[str, torch.Tensor]:
    """The tensors whose names `keep` accepts, only those read from the file."""
    try:
        with safe_open(str(weights), framework="pt", device=device) as f:
            return {k: f.get_tensor(k) for k in f.keys() if keep(k)}
    except Exception as exc:  # safetensors raises its own error types for corrupt files
        raise ValueError(f"cannot read '{weights}': {exc}") from exc


def _of_parts(parts: frozenset[str]) -> Callable[[str], bool]:
    """Tensors of `parts` (+ those of no part): a stage never reads another stage's weights."""
    keep = parts | {None}
    return lambda k: part_of(k) in keep


def read_weights(path: str | Path) -> dict[str, torch.Tensor]:
    """Every tensor of a checkpoint's model.safetensors (all parts; the MLLM lives in mllm/)."""
    return _read_weights(_checked_weights(_checkpoint_dir(path)), _of_parts(frozenset(PARTS)), "cpu")


def read_weights_under(path: str | Path, prefix: str) -> dict[str, torch.Tensor]:
    """The tensors of a checkpoint's model.safetensors named `prefix`..., with the prefix stripped
    (no MLLM is built from them, so mllm/ need not be there)."""
    state = _read_weights(_weights_file(_checkpoint_dir(path)), lambda k: k.startswith(prefix), "cpu")
    return {k[len(prefix):]: t for k, t in state.items()}


def load_policy(policy_cls, path: str | Path, map_location: str | torch.device = "cpu",
                parts: Iterable[str] = PARTS):
    """A `policy_cls` (VLAPolicy, passed in so this module never imports the model) restored from
    the checkpoint directory `path`, in eval mode, with only `parts` built (`parts.py`)."""
    root = _checkpoint_dir(path)
    parts = check_parts(parts)
    cfg = load_config(root)
    stats = _read_json(root / STATS_FILE, "normalisation stats")
    weights = _checked_weights(root)
    if "mllm" in parts:
        from mix3d_core.models.mllm import MLLMEncoder

        built = {"mllm": MLLMEncoder.from_pretrained(root / MLLM_DIR)}
    else:
        built = {"mllm_dims": read_mllm_dims(root)}
    policy = policy_cls(cfg, load_backbone_weights=False, parts=parts, **built)
    state = _read_weights(weights, _of_parts(parts), str(map_location))
    missing, unexpected = policy.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith(_MLLM_PREFIX)]
    if missing or unexpected:
        raise ValueError(
            f"'{weights}' does not match the policy config: missing {missing[:8]}, "
            f"unexpected {unexpected[:8]}"
        )
    policy.load_normalizer_stats(stats)
    return policy.to(map_location).eval()
