"""DiT flow-matching action expert: shapes, styles, masking, flow-matching maths, determinism."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.fusion import Conditioning
from mix3d_core.models.action_expert import ActionExpert, ActionExpertConfig

B, T, DA, DS, D = 2, 6, 7, 8, 32


def cfg(**kw):
    return ActionExpertConfig(action_dim=DA, state_dim=DS, horizon=T, hidden_dim=32, num_layers=3,
                              num_heads=4, cond_dim=D, **kw)


def cond(n=1, L=5):
    return Conditioning([torch.randn(B, L, D) for _ in range(n)], [torch.ones(B, L, dtype=torch.bool)] * n)


def test_config_validation():
    with pytest.raises(ValueError, match="hidden_dim"):
        ActionExpertConfig(hidden_dim=30, num_heads=4)
    with pytest.raises(ValueError, match="horizon"):
        ActionExpertConfig(horizon=0)
    assert ActionExpertConfig.full().num_layers == 16


def test_groot_and_pi_style_shapes():
    torch.manual_seed(0)
    e = ActionExpert(cfg())
    x, s, tau = torch.randn(B, T, DA), torch.randn(B, DS), torch.rand(B)
    assert e(x, tau, s, cond(1)).shape == (B, T, DA)
    assert e(x, tau, s, cond(3)).shape == (B, T, DA)
    with pytest.raises(ValueError, match="pi-style conditioning has 2 layers"):
        e(x, tau, s, cond(2))


def test_pi_style_block_i_attends_layer_i():
    torch.manual_seed(0)
    e = ActionExpert(cfg()).eval()
    x, s, tau = torch.randn(B, T, DA), torch.randn(B, DS), torch.rand(B)
    c = cond(3)
    base = e(x, tau, s, c)
    seen = []
    for blk in e.blocks:
        blk.cross_attn.register_forward_hook(lambda m, a, o: seen.append(a[1]))
    e(x, tau, s, c)
    assert all(seen[i] is c.tokens[i] for i in range(3))
    c.tokens[2] = c.tokens[2] + 1.0
    assert not torch.allclose(e(x, tau, s, c), base)


def test_cond_padding_is_ignored():
    torch.manual_seed(0)
    e = ActionExpert(cfg()).eval()
    x, s, tau = torch.randn(B, T, DA), torch.randn(B, DS), torch.rand(B)
    toks = torch.randn(B, 5, D)
    mask = torch.tensor([[1, 1, 1, 0, 0], [1, 1, 1, 1, 1]], dtype=torch.bool)
    a = e(x, tau, s, Conditioning([toks], [mask]))
    toks2 = toks.clone()
    toks2[0, 3:] = 50.0
    torch.testing.assert_close(e(x, tau, s, Conditioning([toks2], [mask])), a)


def test_extra_cross_attention_is_summed_and_required():
    torch.manual_seed(0)
    e = ActionExpert(cfg(extra_cross_attn=True)).eval()
    x, s, tau = torch.randn(B, T, DA), torch.randn(B, DS), torch.rand(B)
    c = cond(1)
    with pytest.raises(ValueError, match="no extra"):
        e(x, tau, s, c)
    c1 = Conditioning(c.tokens, c.mask, extra=torch.randn(B, 4, D))
    c2 = Conditioning(c.tokens, c.mask, extra=torch.randn(B, 4, D))
    assert not torch.allclose(e(x, tau, s, c1), e(x, tau, s, c2))


def test_loss_is_flow_matching_mse_with_mask():
    torch.manual_seed(0)
    e = ActionExpert(cfg())
    a, s, c = torch.randn(B, T, DA), torch.randn(B, DS), cond()
    eps, tau = torch.randn(B, T, DA), torch.tensor([0.3, 0.8])
    mask = torch.ones(B, T, dtype=torch.bool)
    mask[1, 4:] = False
    x_tau = (1 - tau)[:, None, None] * eps + tau[:, None, None] * a
    err = (e(x_tau, tau, s, c) - (a - eps)).pow(2)
    expected = err[mask].mean()
    torch.testing.assert_close(e.loss(a, s, c, mask, noise=eps, tau=tau), expected)
    assert not torch.allclose(e.loss(a, s, c, None, noise=eps, tau=tau), expected)


def test_euler_sampling_steps_and_determinism():
    torch.manual_seed(0)
    e = ActionExpert(cfg()).eval()
    s, c, noise = torch.randn(B, DS), cond(), torch.randn(B, T, DA)
    calls = []
    h = e.register_forward_hook(lambda m, a, o: calls.append(a[1].clone()))
    out = e.sample(s, c, noise)
    h.remove()
    assert len(calls) == 4 and torch.allclose(calls[-1], torch.full((B,), 0.75))
    torch.testing.assert_close(e.sample(s, c, noise), out)
    # manual Euler
    x = noise
    for k in range(4):
        x = x + 0.25 * e(x, torch.full((B,), k / 4), s, c)
    torch.testing.assert_close(out, x)
    assert e.sample(s, c, noise, num_steps=2).shape == (B, T, DA)


def test_noise_scale_starts_the_euler_integration_from_scaled_noise():
    # sampling from noise n at scale c is sampling from c * n at scale 1; scale 0 starts at the
    # prior's mean, so every noise draw gives the same chunk; the config's value is the default
    torch.manual_seed(0)
    e = ActionExpert(cfg()).eval()
    s, c, noise = torch.randn(B, DS), cond(), torch.randn(B, T, DA)
    torch.testing.assert_close(e.sample(s, c, noise, noise_scale=0.5), e.sample(s, c, 0.5 * noise))
    torch.testing.assert_close(e.sample(s, c, noise, noise_scale=0.0), e.sample(s, c, torch.randn(B, T, DA), noise_scale=0.0))
    assert not torch.allclose(e.sample(s, c, noise), e.sample(s, c, noise, noise_scale=0.0))
    e0 = ActionExpert(cfg(noise_scale=0.0)).eval()
    e0.load_state_dict(e.state_dict())
    torch.testing.assert_close(e0.sample(s, c, noise), e.sample(s, c, noise, noise_scale=0.0))
    torch.testing.assert_close(e0.sample(s, c, noise, noise_scale=1.0), e.sample(s, c, noise))
    with pytest.raises(ValueError, match="noise_scale"):
        cfg(noise_scale=-0.1)
    with pytest.raises(ValueError, match="noise_scale"):
        e.sample(s, c, noise, noise_scale=-1.0)


def test_tau_sampling_follows_beta_1p5_1():
    # s ~ Beta(1.5, 1) has mean 0.6; "groot" maps tau = (0.999 - s)/0.999 (mass near noise, tau -> 0),
    # "literal" maps tau = 0.999 s (mass near data). Both stay in [0, 1).
    from mix3d_core.models.action_expert import ActionExpert, ActionExpertConfig

    torch.manual_seed(0)
    groot = ActionExpert(ActionExpertConfig.tiny()).sample_tau(20000, torch.device("cpu"))
    literal = ActionExpert(ActionExpertConfig.tiny(tau_sampling="literal")).sample_tau(20000, torch.device("cpu"))
    assert 0 <= groot.min() and groot.max() < 1 and 0 <= literal.min() and literal.max() < 1
    assert abs(literal.mean().item() - 0.6 * 0.999) < 0.01
    assert abs(groot.mean().item() - (0.999 - 0.6) / 0.999) < 0.01
    # Beta(1.5, 1) CDF is s^1.5: P(s < 0.5) = 0.354
    assert abs((literal < 0.5 * 0.999).float().mean().item() - 0.5 ** 1.5) < 0.015
    with pytest.raises(ValueError, match="tau_sampling"):
        ActionExpertConfig.tiny(tau_sampling="bogus")


def test_folded_cross_attention_is_the_same_function_and_gradient():
    """`fold=True` computes attention without keys / values for the context (Attention's doc):
    outputs and every gradient equal the projected form's, padding included; the key bias, which
    softmax cancels, gets no gradient in either form beyond rounding."""
    from mix3d_core.models.action_expert import Attention

    torch.manual_seed(0)
    plain, folded = Attention(32, 24, 4), Attention(32, 24, 4, fold=True)
    folded.load_state_dict(plain.state_dict())
    x, ctx = torch.randn(3, 7, 32, requires_grad=True), torch.randn(3, 40, 24, requires_grad=True)
    mask = torch.rand(3, 40) > 0.4
    mask[:, 0] = True
    outs, grads = [], []
    for m in (plain, folded):
        y = m(x, ctx, mask)  # [B, n, D]
        outs.append(y)
        grads.append(torch.autograd.grad((y * torch.linspace(-1, 1, 32)).square().sum(),
                                         [x, ctx, *m.parameters()]))
    torch.testing.assert_close(outs[1], outs[0], atol=1e-5, rtol=1e-5)
    for g_plain, g_folded in zip(*grads):
        torch.testing.assert_close(g_folded, g_plain, atol=1e-5, rtol=1e-4)
    ctx2 = ctx.detach().clone()
    ctx2[~mask] = 50.0  # padded context tokens do not reach the output
    torch.testing.assert_close(folded(x, ctx2, mask), outs[1], atol=1e-5, rtol=1e-5)


def test_folded_expert_loss_matches_and_old_configs_stay_unfolded():
    torch.manual_seed(0)
    plain = ActionExpert(cfg(extra_cross_attn=True))
    folded = ActionExpert(cfg(extra_cross_attn=True, fold_cross_attention=True))
    folded.load_state_dict(plain.state_dict())
    assert all(b.cross_attn.fold and b.extra_attn.fold for b in folded.blocks)
    assert not any(b.cross_attn.fold for b in plain.blocks)
    c = Conditioning(cond(1).tokens, cond(1).mask, extra=torch.randn(B, 4, D))
    a, s, noise, tau = torch.randn(B, T, DA), torch.randn(B, DS), torch.randn(B, T, DA), torch.rand(B)
    torch.testing.assert_close(folded.loss(a, s, c, noise=noise, tau=tau),
                               plain.loss(a, s, c, noise=noise, tau=tau), atol=1e-5, rtol=1e-5)
    # a config.json written before the field existed loads with the projected form
    old = {k: v for k, v in cfg().to_dict().items() if k != "fold_cross_attention"}
    assert ActionExpertConfig.from_dict(old).fold_cross_attention is False
