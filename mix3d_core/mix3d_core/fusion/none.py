"""`none`: the base VLA. The expert conditions on the MLLM hidden states alone; VGGT never runs."""
from __future__ import annotations

from .base import FusionScheme, register_fusion


@register_fusion("none")
class NoFusion(FusionScheme):
    needs_vggt_at_inference = False
    needs_vggt_at_training = False
