"""Which parts of a VLAPolicy one process builds: stage-selective construction.

The split graph (docs/architecture.md, "Node graph") runs the policy's three stages in three
processes. Each builds, imports and loads only the parts its stage runs, so a stage that is
respawned after a crash is back within seconds: the geometry and action stages never import
transformers (about 6 s of a respawn on a 2-core machine), and the action stage does not read
the VGGT's weights (1 B parameters at the full preset).

    part     modules (state-dict prefixes)   runs in
    vggt     vggt                            geometry()
    mllm     mllm                            encode()
    fusion   fusion, geo_position,           encode(): they turn VGGT tokens into conditioning
             geo_objects
    expert   expert                          denoise()

The normalisers are always built: they are a few numbers from stats.json, and every stage checks
the stats file of the checkpoint it serves.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

PARTS = ("vggt", "mllm", "fusion", "expert")
STAGE_PARTS: dict[str, frozenset[str]] = {
    "geometry": frozenset({"vggt"}),
    "encoder": frozenset({"mllm", "fusion"}),
    "action": frozenset({"expert"}),
    "all": frozenset(PARTS),
}
_PREFIXES = {"vggt": ("vggt.",), "mllm": ("mllm.",), "fusion": ("fusion.", "geo_position.", "geo_objects."),
             "expert": ("expert.",)}


@dataclass(frozen=True)
class MLLMDims:
    """What the rest of the policy needs of its MLLM: the width of the conditioning tokens and the
    depth the pi-style expert may condition on. A policy without its MLLM takes them from the
    checkpoint (`checkpoint.read_mllm_dims`) instead of building the model to ask it."""

    hidden_size: int
    num_hidden_layers: int


def check_parts(parts: Iterable[str]) -> frozenset[str]:
    got = frozenset(parts)
    unknown = sorted(got - set(PARTS))
    if unknown or not got:
        raise ValueError(f"policy parts must be a non-empty subset of {PARTS}, got {sorted(got)}")
    return got


def stage_parts(stage: str) -> frozenset[str]:
    """The parts the stage `stage` runs ("geometry", "encoder", "action" or "all")."""
    if stage not in STAGE_PARTS:
        raise ValueError(f"stage must be one of {tuple(STAGE_PARTS)}, got {stage!r}")
    return STAGE_PARTS[stage]


def part_of(key: str) -> str | None:
    """The part a state-dict key belongs to (None: a tensor every policy has)."""
    return next((p for p, prefixes in _PREFIXES.items() if key.startswith(prefixes)), None)


__all__ = ["MLLMDims", "PARTS", "STAGE_PARTS", "check_parts", "part_of", "stage_parts"]
