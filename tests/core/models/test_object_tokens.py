"""Object tokens from the frozen VGGT object head (mix3d_core.models.object_tokens) and their
wiring into the policy (PolicyConfig.geo_objects)."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.object_tokens import (GeoObjectTokens, fourier, heatmap_summary, instruction_summary,
                                             load_geo_object_head)
from mix3d_core.models.vggt.object_head import ObjectHead
from mix3d_core.policy import PolicyConfig, VLAPolicy


def test_heatmap_summary_puts_a_peaked_heatmap_at_its_patch_centre():
    g, o = 4, 2
    centre = torch.full((1, 1, g * g, o), -30.0)
    centre[0, 0, 1 * g + 3, 0] = 30.0  # object 0: row 1, column 3
    centre[0, 0, 2 * g + 0, 1] = 30.0  # object 1: row 2, column 0
    mask = torch.full((1, 1, g * g, o), -30.0)
    mask[0, 0, :2, 1] = 30.0  # object 1 covers 2 of the 16 patches
    s = heatmap_summary(centre, mask, g)  # [1, 1, O, 5]
    assert torch.allclose(s[0, 0, 0, :2], torch.tensor([3.5 / g, 1.5 / g]), atol=1e-5)
    assert torch.allclose(s[0, 0, 1, :2], torch.tensor([0.5 / g, 2.5 / g]), atol=1e-5)
    assert float(s[..., 2].max()) < 1e-4 and float(s[..., 3].min()) > 0.999  # no spread, peak 1
    assert float(s[0, 0, 1, 4]) == pytest.approx(torch.log(torch.tensor(2 / 16 + 1e-4)).item(), abs=1e-4)
    assert float(s[0, 0, 0, 4]) < -9  # object 0 covers nothing


def test_a_flat_heatmap_sits_mid_view_with_the_grid_spread():
    g = 8
    s = heatmap_summary(torch.zeros(1, 1, g * g, 1), torch.zeros(1, 1, g * g, 1), g)
    assert torch.allclose(s[0, 0, 0, :2], torch.tensor([0.5, 0.5]), atol=1e-6)
    # RMS distance of a uniform grid from its centre: sqrt(2 * (g^2 - 1) / 12) / g
    assert float(s[0, 0, 0, 2]) == pytest.approx(((2 * (g * g - 1) / 12) ** 0.5) / g, rel=1e-5)


def test_fourier_features_are_periodic_in_the_finest_band_only():
    uv = torch.tensor([[0.25, 0.5]])
    f = fourier(uv, bands=3)
    assert f.shape == (1, 12)
    assert torch.allclose(f[0, :6].pow(2) + f[0, 6:].pow(2), torch.ones(6), atol=1e-6)  # sin^2 + cos^2


def _tokens(g: int = 4, views: int = 2, dim: int = 16, o: int = 3) -> GeoObjectTokens:
    torch.manual_seed(0)
    return GeoObjectTokens(views, g, dim, o, ObjectHead(dim, o))


def test_object_tokens_follow_the_head_and_leave_it_frozen():
    mod = _tokens()
    geo = torch.randn(2, 2 * 16, 16)
    out = mod(geo)
    assert out.shape == (2, 2 * 3, 16)
    assert not any(p.requires_grad for p in mod.head.parameters())
    out.sum().backward()
    assert mod.encode[0].weight.grad is not None and mod.object_embed.grad is not None
    # the head decides the token: another head's heatmaps give other tokens for the same input
    other = GeoObjectTokens(2, 4, 16, 3, ObjectHead(16, 3))
    other.encode.load_state_dict(mod.encode.state_dict())
    other.object_embed.data.copy_(mod.object_embed.data)
    assert not torch.allclose(other(geo), mod(geo).detach())
    mod.train()
    assert not mod.head.training and mod.encode.training


def test_object_tokens_refuse_a_wrong_token_grid_or_head():
    with pytest.raises(ValueError, match="geometry tokens must be"):
        _tokens()(torch.randn(1, 30, 16))
    with pytest.raises(ValueError, match="objects"):
        GeoObjectTokens(2, 4, 16, 5, ObjectHead(16, 3))


def _obs():
    return {"images": torch.rand(1, 2, 3, 112, 112), "instruction": ["put the carrot on the plate"],
            "state": torch.zeros(1, 8)}


def test_the_policy_gives_the_expert_one_token_per_view_and_object_and_saves_the_head(tmp_path, tiny_vggt_dir):
    """Tiny preset (context `extra`): the 16 object tokens are the DiT's second context; the
    main context is what it is without them."""
    d = tiny_vggt_dir(tmp_path)
    torch.manual_seed(0)
    pol = VLAPolicy(PolicyConfig.tiny(vggt_path=str(d), image_size=112, expert_kw={"horizon": 4}))
    assert pol.config.geo_objects_context == "extra" and pol.config.expert.extra_cross_attn
    head = load_geo_object_head(str(d), 8)
    for k, v in head.state_dict().items():
        assert torch.equal(pol.geo_objects.head.state_dict()[k], v)
    assert all(id(p) not in {id(q) for q in pol.trainable_parameters()} for p in pol.geo_objects.head.parameters())
    obs = _obs()
    geo = pol.geometry(obs["images"])  # [1, 2*64, C]
    cond = pol.encode(obs, geo=geo)
    assert cond.extra.shape == (1, 2 * 8, pol.config.expert.cond_dim)
    out = pol.mllm.encode(obs["images"], obs["instruction"], num_layers=pol.config.cond_layers)
    assert pol.config.geo_objects_semantic
    assert torch.allclose(cond.extra, pol.geo_objects(geo, instruction_summary(out)))
    off = VLAPolicy(PolicyConfig.tiny(vggt_path=str(d), image_size=112, geo_objects=0, expert_kw={"horizon": 4}))
    assert off.geo_objects is None and not off.config.expert.extra_cross_attn
    assert cond.tokens[-1].shape == off.encode(obs, geo=geo).tokens[-1].shape
    pol.save_pretrained(tmp_path / "ckpt")
    again = VLAPolicy.from_pretrained(str(tmp_path / "ckpt"))
    sem = torch.randn(1, pol.mllm.hidden_size)
    assert torch.allclose(again.geo_objects(geo, sem), pol.geo_objects(geo, sem))
    noise = torch.randn(1, 4, 7)
    assert torch.allclose(again.sample_actions(obs, noise=noise), pol.sample_actions(obs, noise=noise), atol=1e-5)


def test_fused_object_tokens_join_the_geometry_tokens(tmp_path, tiny_vggt_dir):
    d = tiny_vggt_dir(tmp_path)
    cfg = PolicyConfig.tiny(vggt_path=str(d), image_size=112, geo_objects_context="fused", expert_kw={"horizon": 4})
    assert not cfg.expert.extra_cross_attn
    pol = VLAPolicy(cfg)
    off = VLAPolicy(cfg.replace(geo_objects=0))
    obs = _obs()
    geo = pol.geometry(obs["images"])
    cond = pol.encode(obs, geo=geo)
    assert cond.extra is None
    assert cond.tokens[-1].shape[1] - off.encode(obs, geo=geo).tokens[-1].shape[1] == 2 * 8


def test_extra_object_tokens_need_the_second_cross_attention():
    with pytest.raises(ValueError, match="extra_cross_attn"):
        PolicyConfig.tiny(expert_kw={"extra_cross_attn": False})


def test_with_extra_appends_to_a_schemes_own_extra_context():
    from mix3d_core.models.conditioning import Conditioning

    t, m = torch.zeros(2, 5, 4), torch.ones(2, 5, dtype=torch.bool)
    objects = torch.ones(2, 3, 4)
    alone = Conditioning([t], [m]).with_extra(objects)
    assert alone.extra is objects and alone.extra_mask is None
    own = Conditioning([t], [m], torch.zeros(2, 6, 4), torch.tensor([[True] * 5 + [False]] * 2)).with_extra(objects)
    assert own.extra.shape == (2, 9, 4) and torch.equal(own.extra[:, 6:], objects)
    assert own.extra_mask.tolist() == [[True] * 5 + [False] + [True] * 3] * 2


def test_a_vggt_without_an_object_head_is_a_clear_error(tmp_path, tiny_vggt_dir):
    d = tiny_vggt_dir(tmp_path, with_head=False)
    with pytest.raises(FileNotFoundError, match="geo_objects=0"):
        VLAPolicy(PolicyConfig.tiny(vggt_path=str(d), image_size=112))


def test_the_none_baseline_gets_no_object_tokens():
    assert VLAPolicy(PolicyConfig.tiny(fusion="none", image_size=112)).geo_objects is None


def test_semantic_object_tokens_start_as_gated_plain_tokens_and_need_the_summary():
    torch.manual_seed(0)
    plain = GeoObjectTokens(2, 4, 16, 3, ObjectHead(16, 3))
    sem = GeoObjectTokens(2, 4, 16, 3, plain.head, sem_dim=5)
    sem.load_state_dict(plain.state_dict(), strict=False)
    geo = torch.randn(2, 2 * 16, 16)
    content = plain(geo) - (plain.object_embed + plain.view_embed[:, None]).reshape(1, 6, 16)
    # zero role, gate sigmoid(2): an untrained semantic policy sees the plain tokens, content scaled
    expect = torch.sigmoid(torch.tensor(2.0)) * content + (plain.object_embed + plain.view_embed[:, None]).reshape(1, 6, 16)
    assert torch.allclose(sem(geo, torch.randn(2, 5)), expect, atol=1e-6)
    with pytest.raises(ValueError, match="instruction summary"):
        sem(geo)


def test_instruction_summary_averages_the_text_tokens_only():
    from types import SimpleNamespace

    h = torch.arange(12.0).reshape(1, 6, 2)  # [B, L, D]
    out = SimpleNamespace(hidden=h, mask=torch.tensor([[True] * 5 + [False]]),
                          visual_mask=torch.tensor([[False, True, True, False, False, False]]),
                          inserted_mask=torch.tensor([[False, False, False, False, True, False]]))
    assert torch.allclose(instruction_summary(out), h[0, [0, 3]].mean(0, keepdim=True))


@pytest.mark.parametrize("semantic", [True, False])
def test_only_semantic_object_tokens_let_a_pooled_readout_pick_the_instructed_object(semantic):
    """The instruction (one-hot of the object asked for) decides which object's u a readout of the
    mean object token must give. Semantic gates can silence the other objects; plain tokens carry
    no instruction, so the pooled readout can only guess."""
    torch.manual_seed(0)
    o, dim = 4, 16
    head = ObjectHead(dim, o)
    with torch.no_grad():
        head.proj.weight.mul_(20.0)  # peaked heatmaps: objects sit at distinct, varied places
    mod = GeoObjectTokens(1, 4, dim, o, head, out_dim=32, sem_dim=o if semantic else None)
    read = torch.nn.Linear(32, 1)
    opt = torch.optim.Adam([*mod.parameters(), *read.parameters()], lr=1e-2)

    def batch(n: int, gen: torch.Generator):
        geo = torch.randn(n, 16, dim, generator=gen)
        with torch.no_grad():
            _, centre = mod.head(geo.reshape(n, 1, 16, dim))
            u = heatmap_summary(centre, centre, 4)[:, 0, :, 0]  # [n, O]
        k = torch.randint(0, o, (n,), generator=gen)
        return geo, torch.nn.functional.one_hot(k, o).float(), u[torch.arange(n), k]

    def error(geo, onehot, u):
        pred = read(mod(geo, onehot if semantic else None).mean(1))[:, 0]
        return (pred - u).pow(2).mean()

    gen = torch.Generator().manual_seed(1)
    for _ in range(800):  # the semantic run plateaus near the guess for ~400 steps, then selects
        loss = error(*batch(64, gen))
        opt.zero_grad(), loss.backward(), opt.step()
    geo, onehot, u = batch(512, torch.Generator().manual_seed(2))
    with torch.no_grad():
        rmse = float(error(geo, onehot, u).sqrt())
    guess = float((u - u.mean()).pow(2).mean().sqrt())
    if semantic:
        assert rmse < 0.2 * guess, (rmse, guess)
    else:
        assert rmse > 0.8 * guess, (rmse, guess)
