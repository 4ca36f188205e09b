"""The policy's VGGT position code (PolicyConfig.geo_position): presets, old configs, and what
it changes: without it the action expert cannot tell where a geometry token sits (a permutation
of the tokens leaves its plan unchanged); with it, it can."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.policy import PolicyConfig

from tiny_policy_kit import H, make_batch, make_policy


def test_presets_and_old_configs():
    assert PolicyConfig.tiny().geo_position == "sincos"
    assert PolicyConfig.tiny().image_size == 224
    d = PolicyConfig.tiny().to_dict()
    d.pop("geo_position")  # a checkpoint saved before the field existed
    assert PolicyConfig.from_dict(d).geo_position == "none"
    with pytest.raises(ValueError, match="geo_position"):
        PolicyConfig.tiny(geo_position="learned")


def _actions_with_permuted_geo(policy, perm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    batch = make_batch()
    policy.eval()
    noise = torch.randn(2, H, 7, generator=torch.Generator().manual_seed(1))
    geo = policy.geometry(batch["images"])  # [B, V*P, 2C]
    a = policy.denoise(policy.encode(batch, geo=geo), batch["state"], noise)
    b = policy.denoise(policy.encode(batch, geo=geo[:, perm]), batch["state"], noise)
    return a, b


@pytest.mark.slow
def test_without_a_code_the_expert_cannot_see_where_a_geometry_token_sits():
    torch.manual_seed(0)
    perm = torch.randperm(128)  # 2 views x 8x8 patches at 112 px
    # geo_objects=0: the object tokens read positions from the patch grid themselves (their own test)
    a, b = _actions_with_permuted_geo(make_policy("gated", geo_position="none", geo_objects=0), perm)
    assert torch.allclose(a, b, atol=1e-5)  # permutation-invariant: position is lost
    a, b = _actions_with_permuted_geo(make_policy("gated", geo_position="sincos", geo_objects=0), perm)
    assert (a - b).abs().max() > 1e-4  # with the code, moving a token changes the plan
