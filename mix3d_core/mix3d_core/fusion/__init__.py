"""VGGT fusion schemes behind one registry: `build_fusion(name, FusionConfig(...))`.

Every module in this package except `base` and `corruption` defines one scheme and registers it
with `@register_fusion(name)` on import; importing the package imports them all, so a new scheme
is a new file here and nothing else.
"""
from __future__ import annotations

import importlib
import pkgutil

from .base import (
    Conditioning,
    FusionConfig,
    FusionScheme,
    build_fusion,
    extend_mask,
    list_fusions,
    masked_mean,
    mllm_layers,
    register_fusion,
)
from .corruption import CORRUPTIONS, corrupt_geometry

_NOT_SCHEMES = {"base", "corruption"}
for _mod in pkgutil.iter_modules(__path__):
    if _mod.name not in _NOT_SCHEMES and not _mod.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_mod.name}")

__all__ = [
    "CORRUPTIONS",
    "Conditioning",
    "FusionConfig",
    "FusionScheme",
    "build_fusion",
    "corrupt_geometry",
    "extend_mask",
    "list_fusions",
    "masked_mean",
    "mllm_layers",
    "register_fusion",
]
