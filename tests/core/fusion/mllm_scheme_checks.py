"""Shared fixtures and checks for the fusion schemes that hook into the MLLM (early, tokens3d,
mid_layer, spatial_forcing, visual), run against a tiny Qwen3-VL built offline.
Geometry is random `[B, V*P, 2C]` (P = 6x6 patches per view), independent of the VGGT code."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.fusion import FusionConfig, build_fusion
from mix3d_core.models.mllm import MLLMConfig, MLLMEncoder

B, V, P, C2, D = 2, 2, 36, 32, 128
INSTRUCTIONS = ["pick up the cube", "put the red block into the blue bowl"]


@pytest.fixture(scope="module")
def mllm() -> MLLMEncoder:
    return MLLMEncoder.from_config(MLLMConfig.tiny())


@pytest.fixture
def images() -> torch.Tensor:
    return torch.rand(B, V, 3, 128, 128, generator=torch.Generator().manual_seed(0))  # [B, V, 3, H, W]


@pytest.fixture
def geo() -> torch.Tensor:
    return torch.randn(B, V * P, C2, generator=torch.Generator().manual_seed(1))  # [B, V*P, 2C]


def make(name: str, **kw):
    torch.manual_seed(0)
    return build_fusion(name, FusionConfig(d_model=D, d_vggt=C2, num_heads=4, **kw))


def run(scheme, mllm, images, geo, num_layers: int = 1):
    scheme.begin(geo)
    out = mllm.encode(images, INSTRUCTIONS, num_layers=num_layers)
    return out, scheme.fuse(out, geo)


def hook_ids(mllm) -> set:
    """Every hook registered on the MLLM (transformers installs some of its own)."""
    ids = {("input", k) for k in mllm._input_hooks}
    for name, m in mllm.named_modules():
        ids |= {(name, "fwd", k) for k in m._forward_hooks} | {(name, "pre", k) for k in m._forward_pre_hooks}
    return ids


def check_detach_restores(scheme, mllm, images, geo, changes_hidden: bool) -> None:
    with torch.no_grad():
        before = mllm.encode(images, INSTRUCTIONS).hidden
        hooks = hook_ids(mllm)
        scheme.attach(mllm)
        assert hook_ids(mllm) > hooks
        during, _ = run(scheme, mllm, images, geo)
        scheme.detach()
        after = mllm.encode(images, INSTRUCTIONS).hidden
    assert torch.equal(before, after)
    assert hook_ids(mllm) == hooks
    same = during.hidden.shape == before.shape and torch.allclose(during.hidden, before)
    assert same != changes_hidden


def run_inference_without_geo(name: str, mllm, images):
    """Scheme `name` (an alignment-only one: no VGGT at inference) in eval mode, run with no
    geometry; returns (scheme, MLLM output, conditioning), the scheme detached and holding no loss."""
    scheme = make(name)
    assert not scheme.needs_vggt_at_inference
    scheme.attach(mllm)
    scheme.eval()
    with torch.no_grad():
        out, cond = run(scheme, mllm, images, None)
    scheme.detach()
    assert scheme.aux_losses() == {}
    return scheme, out, cond


def check_one_step_trains_every_param(scheme, mllm, images, geo) -> None:
    scheme.attach(mllm)
    try:
        scheme.train()
        opt = torch.optim.Adam(scheme.parameters(), lr=1e-2)
        out, cond = run(scheme, mllm, images, geo)
        loss = (cond.tokens[0][cond.mask[0]] ** 2).mean()
        weights = scheme.aux_weights()
        loss = loss + sum(weights[k] * v for k, v in scheme.aux_losses().items())
        before = {n: p.detach().clone() for n, p in scheme.named_parameters()}
        assert before, "scheme has no parameters"
        loss.backward()
        opt.step()
        for n, p in scheme.named_parameters():
            assert not torch.equal(before[n], p.detach()), f"{n} did not change"
        assert not any(n.startswith("_mllm") or "model." in n for n in before), "MLLM params leaked into the scheme"
    finally:
        scheme.detach()
        mllm.zero_grad(set_to_none=True)
