"""GatedFusion against a hand computation of the paper's equations (section 4.1)."""
from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch

from mix3d_core.fusion import FusionConfig, build_fusion, masked_mean

D, DV, B, L, N = 16, 12, 3, 7, 5


def mllm_out(layers: int, mask: torch.Tensor | None = None) -> SimpleNamespace:
    hs = [torch.randn(B, L, D) for _ in range(layers)]
    m = torch.ones(B, L, dtype=torch.bool) if mask is None else mask
    return SimpleNamespace(hidden=hs[-1], layers=hs, mask=m)


def hand_gated(h, mask, geo, w_proj, gate):
    """Equations 1-5 written out with explicit matrices, position by position."""
    f_geo = geo @ w_proj.weight.T + w_proj.bias  # [B, N, D]
    out = torch.empty(B, N, D)
    for b in range(B):
        real = h[b][mask[b]]
        s = real.sum(0) / real.shape[0]  # 1/L sum over the real tokens
        for j in range(N):
            z = torch.cat([s, f_geo[b, j]])
            g = torch.sigmoid(gate.w_gate.weight @ z + gate.w_gate.bias)
            out[b, j] = g * (gate.w_s.weight @ s) + (1 - g) * (gate.w_g.weight @ f_geo[b, j])
    return torch.cat([h, out], dim=1)


def test_gated_matches_paper_equations():
    torch.manual_seed(0)
    mask = torch.ones(B, L, dtype=torch.bool)
    mask[1, 4:] = False
    mask[2, 1:] = False
    out = mllm_out(1, mask)
    geo = torch.randn(B, N, DV)
    fusion = build_fusion("gated", FusionConfig(d_model=D, d_vggt=DV))
    cond = fusion.fuse(out, geo)
    assert len(cond.tokens) == 1 and cond.extra is None
    expected = hand_gated(out.hidden, mask, geo, fusion.w_proj, fusion.gates["0"])
    torch.testing.assert_close(cond.tokens[0], expected, rtol=1e-5, atol=1e-5)
    # mask extended: padding kept, the N fused tokens are real
    assert cond.mask[0].shape == (B, L + N)
    assert torch.equal(cond.mask[0][:, :L], mask) and cond.mask[0][:, L:].all()


def test_masked_mean_ignores_padding():
    h = torch.randn(2, 6, D)
    mask = torch.tensor([[1, 1, 1, 0, 0, 0], [1, 1, 1, 1, 1, 1]], dtype=torch.bool)
    m = masked_mean(h, mask)
    torch.testing.assert_close(m[0, 0], h[0, :3].mean(0))
    torch.testing.assert_close(m[1, 0], h[1].mean(0))
    h2 = h.clone()
    h2[0, 3:] = 1e6  # garbage in the padding must not move the summary
    torch.testing.assert_close(masked_mean(h2, mask), m)


def test_pi_style_layers_have_distinct_gates_and_shared_projection():
    torch.manual_seed(0)
    n_layers = 4
    fusion = build_fusion("gated", FusionConfig(d_model=D, d_vggt=DV, num_layers=n_layers))
    assert sorted(fusion.gates) == ["0", "1", "2", "3"]
    params = [dict(fusion.gates[str(i)].named_parameters()) for i in range(n_layers)]
    for i in range(n_layers):
        for j in range(i + 1, n_layers):
            for name in params[i]:
                assert params[i][name] is not params[j][name]
                assert not torch.equal(params[i][name], params[j][name])
    out = mllm_out(n_layers)
    geo = torch.randn(B, N, DV)
    cond = fusion.fuse(out, geo)
    assert len(cond.tokens) == n_layers
    for i, t in enumerate(cond.tokens):
        expected = hand_gated(out.layers[i], out.mask, geo, fusion.w_proj, fusion.gates[str(i)])
        torch.testing.assert_close(t, expected, rtol=1e-5, atol=1e-5)
    # F_geo projected once: one projection module, shared
    assert sum(1 for n, _ in fusion.named_modules() if n.endswith("w_proj")) == 1


@pytest.mark.parametrize(
    "k,fused", [(0, [0, 1, 2, 3, 4, 5]), (1, [0, 2, 4]), (2, [0, 3]), (5, [0]), (9, [0])]
)
def test_sparse_k_fuses_exactly_the_expected_layers(k, fused):
    n_layers = 6
    fusion = build_fusion("gated", FusionConfig(d_model=D, d_vggt=DV, num_layers=n_layers, sparse_k=k))
    assert sorted(int(i) for i in fusion.gates) == fused
    out = mllm_out(n_layers)
    cond = fusion.fuse(out, torch.randn(B, N, DV))
    for i, (t, m) in enumerate(zip(cond.tokens, cond.mask)):
        if i in fused:
            assert t.shape == (B, L + N, D) and m.shape == (B, L + N)
            torch.testing.assert_close(t[:, :L], out.layers[i])
        else:
            assert t is out.layers[i] and m.shape == (B, L)


def test_gated_rejects_missing_or_misshaped_geometry():
    fusion = build_fusion("gated", FusionConfig(d_model=D, d_vggt=DV))
    with pytest.raises(ValueError, match="gated"):
        fusion.fuse(mllm_out(1), None)
    with pytest.raises(ValueError, match="geo must be"):
        fusion.fuse(mllm_out(1), torch.randn(B, N, DV + 2))
