"""Shared plumbing of the fusion schemes that act *inside* the MLLM (early, tokens3d, mid_layer,
spatial_forcing, visual): they keep the geometry of the current observation from `begin`, own
the hook handles `attach` makes, and `detach` removes every one of them.

The MLLM (`mix3d_core.models.mllm.MLLMEncoder`) is held by plain reference, not registered as a
submodule, so the scheme's parameters, state_dict and optimizer groups stay its own.
"""
from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from .base import FusionConfig, FusionScheme


class MLLMHookScheme(FusionScheme):
    def __init__(self, cfg: FusionConfig) -> None:
        super().__init__(cfg)
        self._handles: list[Any] = []
        self._geo: Tensor | None = None
        self.__dict__["_mllm"] = None

    @property
    def mllm(self) -> nn.Module:
        if self._mllm is None:
            raise RuntimeError(f"fusion scheme '{self.name}' is not attached to an MLLM (call attach(mllm))")
        return self._mllm

    def attach(self, mllm: nn.Module) -> None:
        if self._handles:
            raise RuntimeError(f"fusion scheme '{self.name}' is already attached; detach() first")
        if getattr(mllm, "hidden_size", self.cfg.d_model) != self.cfg.d_model:
            raise ValueError(
                f"fusion scheme '{self.name}': MLLM hidden size {mllm.hidden_size} != "
                f"FusionConfig.d_model {self.cfg.d_model}")
        self.__dict__["_mllm"] = mllm
        self._handles = list(self._register(mllm))

    def _register(self, mllm: nn.Module) -> list[Any]:
        """Make the hooks; return their handles (each has `.remove()`)."""
        return []

    def detach(self) -> None:
        for h in self._handles:
            h.remove()
        self._handles = []
        self.__dict__["_mllm"] = None
        self._geo = None

    def begin(self, geo: Tensor | None) -> None:
        super().begin(geo)
        if geo is not None or self.needs_vggt_at_inference:
            geo = self.require_geo(geo)
        self._geo = geo

    def layer_index(self, mllm: nn.Module) -> int:
        """The decoder layer a scheme hooks: cfg.layer_index, or the middle one."""
        n = int(mllm.num_hidden_layers)
        k = (n - 1) // 2 if self.cfg.layer_index is None else self.cfg.layer_index
        if not 0 <= k < n:
            raise ValueError(f"fusion scheme '{self.name}': layer_index {k} outside the MLLM's {n} layers")
        return k


def replace_output(output: Any, new: Tensor) -> Any:
    """A decoder layer's forward output with its hidden states replaced (tensor or tuple)."""
    if isinstance(output, tuple):
        return (new, *output[1:])
    return new


def output_hidden(output: Any) -> Tensor:
    return output[0] if isinstance(output, tuple) else output
