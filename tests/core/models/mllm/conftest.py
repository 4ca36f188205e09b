"""Tiny Qwen-VL encoders shared by the MLLM tests (built once per session, offline)."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.mllm import MLLMConfig, MLLMEncoder


@pytest.fixture(scope="session")
def tiny_qwen3() -> MLLMEncoder:
    return MLLMEncoder.from_config(MLLMConfig.tiny())


@pytest.fixture(scope="session")
def saved_qwen3(tiny_qwen3, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny_qwen3_vl")
    tiny_qwen3.save_pretrained(out)
    return out


@pytest.fixture
def views() -> torch.Tensor:
    return torch.rand(2, 2, 3, 128, 128, generator=torch.Generator().manual_seed(0))  # [B, V, 3, H, W]
