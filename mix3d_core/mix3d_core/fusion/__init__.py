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
    extend_mask,
    masked_mean,
    mllm_layers,
    register_fusion,
)
from .base import _REGISTRY
from .corruption import CORRUPTIONS, corrupt_geometry

_NOT_SCHEMES = {"base", "corruption"}
for _mod in pkgutil.iter_modules(__path__):
    if _mod.name not in _NOT_SCHEMES and not _mod.name.startswith("_"):
        importlib.import_module(f"{__name__}.{_mod.name}")


# The lookups live here, not in base: every scheme module imports base, and only the package
# has imported them all (so base never imports the package back).
def list_fusions() -> list[str]:
    return sorted(_REGISTRY)


def fusion_scheme(name: str) -> type[FusionScheme]:
    """The registered class of `name` (its class attributes declare what the scheme needs)."""
    if name not in _REGISTRY:
        raise KeyError(f"unknown fusion scheme '{name}'; registered: {sorted(_REGISTRY)}")
    return _REGISTRY[name]


def build_fusion(name: str, cfg: FusionConfig) -> FusionScheme:
    return fusion_scheme(name)(cfg)


__all__ = [
    "CORRUPTIONS",
    "Conditioning",
    "FusionConfig",
    "FusionScheme",
    "build_fusion",
    "corrupt_geometry",
    "extend_mask",
    "fusion_scheme",
    "list_fusions",
    "masked_mean",
    "mllm_layers",
    "register_fusion",
]
