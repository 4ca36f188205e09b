"""Every registered fusion scheme, in the real tiny policy: ~50 steps on a fixed batch lower the
action loss; one step moves the scheme's own parameters and no VGGT parameter."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.fusion import list_fusions

from tiny_policy_kit import H, make_batch, make_policy, obs_of, optimizer

SCHEMES = list_fusions()


def test_all_ten_schemes_are_registered():
    assert set(SCHEMES) == {"none", "ae_fusion", "early", "concat", "cross_attn", "gated",
                            "tokens3d", "mid_layer", "spatial_forcing", "visual"}


@pytest.mark.slow
@pytest.mark.parametrize("name", SCHEMES)
def test_scheme_trains_and_only_its_params_and_not_vggt_move(name):
    policy = make_policy(name)
    batch = make_batch()
    policy.fit_normalizers(batch["actions"], batch["state"])
    noise = torch.randn(2, H, 7, generator=torch.Generator().manual_seed(3))
    opt = optimizer(policy, lr=1e-3)
    vggt0 = {k: v.clone() for k, v in policy.vggt.state_dict().items()}
    fusion0 = {k: v.clone() for k, v in policy.fusion.state_dict().items()}
    policy.train()

    losses = []
    for step in range(50):
        loss = policy.compute_loss(batch, noise=noise)
        assert set(policy.last_losses) >= {"action", "total"}
        opt.zero_grad()
        loss.backward()
        if step == 0:
            assert all(p.grad is None for p in policy.vggt.parameters())
        opt.step()
        losses.append(policy.last_losses["action"])
        if step == 0 and fusion0:
            moved = [k for k, v in policy.fusion.state_dict().items() if not torch.equal(v, fusion0[k])]
            assert moved, f"{name}: one step changed none of its own parameters"
        if step == 0:
            assert all(torch.equal(v, vggt0[k]) for k, v in policy.vggt.state_dict().items())
    assert sum(losses[-5:]) / 5 < 0.5 * sum(losses[:5]) / 5, (name, losses[:5], losses[-5:])
    assert all(torch.equal(v, vggt0[k]) for k, v in policy.vggt.state_dict().items())
    aux = policy.fusion.aux_losses()
    if aux:
        assert set(aux) <= set(policy.last_losses)
        w = policy.fusion.aux_weights()
        expected = policy.last_losses["action"] + sum(w[k] * policy.last_losses[k] for k in aux)
        assert abs(policy.last_losses["total"] - expected) < 1e-4
    policy.eval()
    assert policy.sample_actions(obs_of(batch), noise=noise).shape == (2, H, 7)


def test_none_scheme_has_no_parameters():
    assert sum(p.numel() for p in make_policy("none").fusion.parameters()) == 0
