"""Load / save VGGT weights from a local directory (never the hub).

A VGGT directory holds `model.safetensors` (preferred) or a plain state-dict `model.pt`, and
optionally `config.json` (a `VGGTConfig` dict; the official facebook/VGGT-1B one, which only names
img_size / patch_size / embed_dim, works too). Official `track_head.*` weights are dropped with a log
line because mix3d builds no track head.
"""
from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Mapping

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor

from .vggt import VGGT, VGGTConfig

logger = logging.getLogger(__name__)

WEIGHT_FILES = ("model.safetensors", "model.pt")
CONFIG_FILE = "config.json"
# Keys of the official hub config with no counterpart here.
_OFFICIAL_ONLY_CONFIG_KEYS = ("enable_track",)
_HEAD_PREFIXES = {"enable_camera": "camera_head.", "enable_depth": "depth_head.", "enable_point": "point_head."}


def find_weights(path: str | Path) -> Path:
    """The weight file inside VGGT directory `path` (or `path` itself if it is such a file)."""
    p = Path(path)
    if p.is_file():
        if p.name.endswith((".safetensors", ".pt")):
            return p
        raise ValueError(f"VGGT weights must be .safetensors or .pt, got {p}")
    if not p.is_dir():
        raise FileNotFoundError(f"VGGT directory not found: {p}")
    for name in WEIGHT_FILES:
        if (p / name).is_file():
            return p / name
    raise FileNotFoundError(f"no VGGT weights in {p}: expected one of {', '.join(WEIGHT_FILES)}")


def read_state_dict(file: str | Path) -> dict[str, Tensor]:
    """Tensors of a .safetensors file or a plain state-dict .pt (loaded with weights_only=True)."""
    file = Path(file)
    if file.suffix == ".safetensors":
        return load_file(str(file), device="cpu")
    obj = torch.load(file, map_location="cpu", weights_only=True)
    if not isinstance(obj, Mapping) or not all(isinstance(k, str) and isinstance(v, Tensor) for k, v in obj.items()):
        raise ValueError(f"{file} is not a plain state dict (a mapping of names to tensors)")
    return dict(obj)


def read_config(directory: str | Path) -> VGGTConfig | None:
    """`config.json` of a VGGT directory as a VGGTConfig (fields it omits: VGGT-1B), or None."""
    file = Path(directory) / CONFIG_FILE
    if not file.is_file():
        return None
    data = json.loads(file.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{file} must hold a JSON object")
    for key in _OFFICIAL_ONLY_CONFIG_KEYS:
        if key in data:
            logger.info("%s: ignoring %s=%r (mix3d builds no track head)", file, key, data.pop(key))
    try:
        return VGGTConfig.from_dict(data)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{file}: {err}") from err


def load_vggt(
    path: str | Path,
    config: VGGTConfig | None = None,
    *,
    with_heads: bool = True,
    device: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
) -> VGGT:
    """Build VGGT and load its weights strictly from local directory (or weight file) `path`.

    The config is `config`, else the directory's `config.json`, else VGGT-1B. `with_heads=False`
    builds the aggregator only (what geometry features need) and skips the head weights.
    Returns the model in eval mode.
    """
    weights = find_weights(path)
    cfg = config or read_config(weights.parent) or VGGTConfig.full()
    if not with_heads:
        cfg = VGGTConfig.from_dict({"enable_camera": False, "enable_depth": False, "enable_point": False}, base=cfg)
    state = read_state_dict(weights)

    dropped = [k for k in state if k.startswith("track_head.")]
    if dropped:
        logger.info("%s: dropped %d track_head.* tensors (no track head in mix3d)", weights, len(dropped))
    for flag, prefix in _HEAD_PREFIXES.items():
        if not getattr(cfg, flag):
            unused = [k for k in state if k.startswith(prefix)]
            if unused:
                logger.info("%s: skipped %d %s* tensors (head disabled)", weights, len(unused), prefix)
                dropped += unused
    for k in dropped:
        del state[k]

    # Build without allocating random weights, then adopt the loaded tensors.
    with torch.device("meta"):
        model = VGGT(cfg)
    try:
        model.load_state_dict(state, strict=True, assign=True)
    except RuntimeError as err:
        raise RuntimeError(f"VGGT weights in {weights} do not match the config: {err}") from err
    model.aggregator.reset_buffers()
    model.to(device=device, dtype=dtype)
    return model.eval()


def save_vggt(model: VGGT, directory: str | Path) -> Path:
    """Write `model.safetensors` and `config.json` into `directory` (created); returns the weight path."""
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(out / WEIGHT_FILES[0]))
    (out / CONFIG_FILE).write_text(json.dumps(model.config.to_dict(), indent=2) + "\n")
    return out / WEIGHT_FILES[0]
