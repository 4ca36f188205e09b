"""Test-time ablation hooks: the shuffle corruption, the fusion-path-only corruption wrapper, and
GatedFusion's pinned gate against the paper's blend with g fixed by hand."""
from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from mix3d_core.fusion import CORRUPTIONS, FusionConfig, build_fusion, corrupt_geometry, masked_mean
from mix3d_core.fusion.corruption import CorruptedInput

D, DV, B, L, N = 16, 12, 3, 7, 5


def test_shuffle_permutes_each_samples_tokens_across_positions():
    torch.manual_seed(0)
    geo = torch.randn(B, N, DV)
    out = corrupt_geometry(geo, "shuffle", torch.Generator().manual_seed(1))
    assert out.shape == geo.shape and not torch.equal(out, geo)
    for b in range(B):  # the same rows, in another order, per sample
        rows = sorted(map(tuple, geo[b].tolist()))
        assert sorted(map(tuple, out[b].tolist())) == rows
    again = corrupt_geometry(geo, "shuffle", torch.Generator().manual_seed(1))
    assert torch.equal(out, again)  # a generator makes it reproducible


def test_every_mode_keeps_the_shape_and_unknown_modes_are_refused():
    geo = torch.randn(B, N, DV)
    assert "shuffle" in CORRUPTIONS
    for mode in CORRUPTIONS:
        assert corrupt_geometry(geo, mode).shape == geo.shape
    with pytest.raises(ValueError, match="unknown geometry corruption"):
        corrupt_geometry(geo, "blur")
    with pytest.raises(ValueError, match="unknown geometry corruption"):
        CorruptedInput("blur")


def test_corrupted_input_corrupts_the_wrapped_modules_input_only():
    geo = torch.randn(B, N, DV)
    keep = geo.clone()
    shift = nn.Linear(DV, DV)
    wrapped = CorruptedInput("zero", then=shift)
    assert torch.allclose(wrapped(geo), shift(torch.zeros_like(geo)))
    assert torch.equal(geo, keep)  # the caller's tensor (e.g. the object tokens' input) is untouched
    assert torch.equal(CorruptedInput("zero")(geo), torch.zeros_like(geo))
    assert list(CorruptedInput("noise", then=None).parameters()) == []


@pytest.mark.parametrize("pin", [0.0, 1.0])
def test_pinned_gate_gives_the_blend_with_g_fixed(pin):
    torch.manual_seed(0)
    fusion = build_fusion("gated", FusionConfig(d_model=D, d_vggt=DV))
    h, mask, geo = torch.randn(B, L, D), torch.ones(B, L, dtype=torch.bool), torch.randn(B, N, DV)
    out = SimpleNamespace(hidden=h, layers=[h], mask=mask)
    learned = fusion.fuse(out, geo).tokens[0][:, L:]
    fusion.gate_pin = pin
    pinned = fusion.fuse(out, geo).tokens[0][:, L:]
    gate = fusion.gates["0"]
    s, f_geo = masked_mean(h, mask), fusion.w_proj(geo)
    expected = gate.w_s(s).expand(-1, N, -1) if pin == 1.0 else gate.w_g(f_geo)
    assert torch.allclose(pinned, expected, atol=1e-6)
    assert not torch.allclose(pinned, learned)
    fusion.gate_pin = None  # back to the learned gate
    assert torch.equal(fusion.fuse(out, geo).tokens[0][:, L:], learned)
    with pytest.raises(ValueError, match="gate_pin"):
        fusion.gate_pin = 0.5
