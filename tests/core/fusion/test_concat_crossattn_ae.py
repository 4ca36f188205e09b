"""concat / cross_attn (GateMixer) / ae_fusion / none shapes and maths; geometry corruption."""
from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from mix3d_core.fusion import FusionConfig, build_fusion, corrupt_geometry, list_fusions

D, DV, B, L, N = 16, 12, 2, 5, 4


def out_(layers=1):
    hs = [torch.randn(B, L, D) for _ in range(layers)]
    mask = torch.ones(B, L, dtype=torch.bool)
    mask[0, 3:] = False
    return SimpleNamespace(hidden=hs[-1], layers=hs, mask=mask)


def test_registry_has_my_schemes_and_rejects_unknown():
    assert {"none", "gated", "concat", "cross_attn", "ae_fusion"} <= set(list_fusions())
    with pytest.raises(KeyError, match="unknown fusion scheme 'nope'"):
        build_fusion("nope", FusionConfig(d_model=D, d_vggt=DV))


def test_gatemixer_splits_frame_and_global_halves():
    torch.manual_seed(0)
    f = build_fusion("concat", FusionConfig(d_model=D, d_vggt=DV))
    geo = torch.randn(B, N, DV)
    mx = f.mixer
    frame, glob = geo[..., : DV // 2], geo[..., DV // 2:]
    g = torch.sigmoid(geo @ mx.w_mix.weight.T + mx.w_mix.bias)
    expected = mx.w_out(mx.norm(g * frame + (1 - g) * glob))
    cond = f.fuse(out_(), geo)
    torch.testing.assert_close(cond.tokens[0][:, L:], expected)
    assert cond.mask[0].shape == (B, L + N) and cond.mask[0][:, L:].all()


def test_cross_attn_is_residual_and_masks_padding():
    torch.manual_seed(0)
    f = build_fusion("cross_attn", FusionConfig(d_model=D, d_vggt=DV, num_heads=2))
    o, geo = out_(), torch.randn(B, N, DV)
    cond = f.fuse(o, geo)
    f_geo = f.mixer(geo)
    a, _ = f.attn[0](f_geo, o.hidden, o.hidden, key_padding_mask=~o.mask)
    torch.testing.assert_close(cond.tokens[0][:, L:], a + f_geo)
    o2 = SimpleNamespace(hidden=o.hidden.clone(), layers=None, mask=o.mask)
    o2.hidden[0, 3:] = 100.0  # padding content must not matter
    torch.testing.assert_close(f.fuse(o2, geo).tokens[0][:, L:], cond.tokens[0][:, L:])


def test_ae_fusion_puts_projected_geometry_in_extra():
    f = build_fusion("ae_fusion", FusionConfig(d_model=D, d_vggt=DV))
    o, geo = out_(), torch.randn(B, N, DV)
    cond = f.fuse(o, geo)
    assert cond.tokens[0] is o.hidden
    torch.testing.assert_close(cond.extra, f.w_proj(geo))


def test_none_passes_hidden_states_and_skips_vggt():
    f = build_fusion("none", FusionConfig(d_model=D, d_vggt=DV, num_layers=3))
    o = out_(3)
    cond = f.fuse(o, None)
    assert [t is h for t, h in zip(cond.tokens, o.layers)] == [True] * 3
    assert not f.needs_vggt_at_inference and not f.needs_vggt_at_training


def test_corruption_modes():
    torch.manual_seed(0)
    geo = torch.randn(B, 200, DV) * 3 + 2
    assert corrupt_geometry(geo, "none") is geo
    assert not corrupt_geometry(geo, "zero").any()
    n = corrupt_geometry(geo, "noise")
    assert n.shape == geo.shape and not torch.allclose(n, geo)
    torch.testing.assert_close(n.mean(1), geo.mean(1), atol=0.8, rtol=0.2)
    torch.testing.assert_close(n.std(1), geo.std(1), atol=0.8, rtol=0.2)
    with pytest.raises(ValueError, match="unknown geometry corruption"):
        corrupt_geometry(geo, "blur")
