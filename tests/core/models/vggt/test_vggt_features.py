"""geometry_features: last layer, patch tokens only, per view concatenated."""
from __future__ import annotations

import torch

from mix3d_core.models.vggt import VGGT, GeometryEncoder, geometry_features


def test_features_are_last_layer_patch_tokens_per_view(tiny_vggt: VGGT) -> None:
    x = torch.rand(2, 3, 3, 112, 112)
    feats = geometry_features(tiny_vggt, x)
    assert feats.shape == (2, 3 * 64, 128)
    assert not feats.requires_grad
    with torch.no_grad():
        layers, start = tiny_vggt.aggregator(x)
    last = layers[-1]
    for v in range(3):
        assert torch.equal(feats[:, v * 64 : (v + 1) * 64], last[:, v, start:])
    # the aggregator alone gives the same result
    assert torch.equal(geometry_features(tiny_vggt.aggregator, x), feats)


def test_features_can_carry_gradients(tiny_vggt: VGGT) -> None:
    feats = geometry_features(tiny_vggt, torch.rand(1, 2, 3, 112, 112), requires_grad=True)
    assert feats.requires_grad


def test_geometry_encoder_is_frozen_and_stays_in_eval(tiny_vggt: VGGT) -> None:
    model = VGGT(tiny_vggt.config)
    model.load_state_dict(tiny_vggt.state_dict())
    enc = GeometryEncoder(model)
    enc.train()
    assert not enc.training and not enc.aggregator.training
    assert all(not p.requires_grad for p in enc.parameters())
    assert enc.out_dim == 128 and enc.num_tokens(112, 112, views=2) == 128
    x = torch.rand(1, 2, 3, 112, 112)
    assert enc(x).shape == (1, 128, 128)
    assert torch.equal(enc(x), geometry_features(tiny_vggt, x))


def test_wrong_model_type_is_rejected() -> None:
    import pytest

    with pytest.raises(TypeError, match="VGGT or an Aggregator"):
        geometry_features(torch.nn.Linear(2, 2), torch.rand(1, 1, 3, 14, 14))  # type: ignore[arg-type]
