"""The object lift (mix3d_core.models.vggt.object_lift): per-object quadratic maps from the object
head's soft-argmax to world positions, and their place in the object tokens."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from mix3d_core.models.object_tokens import GeoObjectTokens
from mix3d_core.models.vggt.object_head import ObjectHead
from mix3d_core.models.vggt.object_lift import (MIN_SCENES, fit_object_lift, lift_from_fit, load_object_lift,
                                                save_object_lift)


def _camera(uv, h):  # a smooth image-to-table map for an object at height h
    u, v = uv[..., 0], uv[..., 1]
    return np.stack([0.2 + 0.5 * u + 0.1 * u * v, -0.3 + 0.6 * v - 0.05 * v * v + h * u, np.full_like(u, h)], -1)


def test_fit_recovers_each_objects_map_and_skips_the_unseen():
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1, (100, 3, 2))
    world = np.stack([_camera(uv[:, k], 0.02 * (k + 1)) for k in range(3)], 1)  # [N, O, 3]
    vis = np.ones((100, 3), bool)
    vis[MIN_SCENES - 1:, 2] = False  # object 2 seen in too few scenes
    W, fitted = fit_object_lift(uv, world, vis)
    assert fitted.tolist() == [True, True, False]
    lift = lift_from_fit(uv, world, vis)
    test = rng.uniform(0, 1, (10, 3, 2))
    with torch.no_grad():
        out = lift(torch.from_numpy(test).float()).numpy()
    for k in (0, 1):
        np.testing.assert_allclose(out[:, k], _camera(test[:, k], 0.02 * (k + 1)), atol=1e-4)
    np.testing.assert_allclose(out[:, 2], np.broadcast_to(lift.mean.numpy(), (10, 3)), atol=1e-6)
    z = lift.normalised(torch.from_numpy(test).float())
    assert torch.allclose(z[:, 2], torch.zeros(10, 3), atol=1e-6)  # the unseen object sits at the mean


def test_save_and_load_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    uv = rng.uniform(0, 1, (50, 2, 2))
    world = np.stack([_camera(uv[:, k], 0.03) for k in range(2)], 1)
    lift = lift_from_fit(uv, world, np.ones((50, 2), bool))
    save_object_lift(lift, tmp_path / "d", ["a", "b"], {"mean": 0.5})
    again, meta = load_object_lift(tmp_path / "d")
    assert meta["object_names"] == ["a", "b"] and meta["heldout_xy_cm"] == {"mean": 0.5}
    x = torch.rand(4, 2, 2)
    assert torch.equal(again(x), lift(x))
    with pytest.raises(FileNotFoundError, match="no object lift"):
        load_object_lift(tmp_path)


def test_lifted_tokens_start_as_the_plain_ones_then_see_the_world_position():
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    uv = rng.uniform(0, 1, (50, 3, 2))
    lift = lift_from_fit(uv, np.stack([_camera(uv[:, k], 0.02) for k in range(3)], 1), np.ones((50, 3), bool))
    head = ObjectHead(16, 3)
    plain = GeoObjectTokens(2, 4, 16, 3, head)
    lifted = GeoObjectTokens(2, 4, 16, 3, head, lift=lift)
    assert not any(p.requires_grad for p in lifted.lift.parameters()) and "lift.weights" in lifted.state_dict()
    # the plain tokens' weights load into the lifted module unchanged (a warm start): only the
    # lift and its encoder are new, and the encoder's zero last layer leaves the output as it was
    missing, unexpected = lifted.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and {k.split(".")[0] for k in missing} == {"lift", "lift_encode"}
    geo = torch.randn(2, 2 * 16, 16)
    with torch.no_grad():
        assert torch.equal(lifted(geo), plain(geo))
        torch.nn.init.normal_(lifted.lift_encode[2].weight)  # as training would move it
        a = lifted(geo)
        assert not torch.allclose(a, plain(geo))
        lifted.lift.weights[:, 0] += 1.0  # move every object 1 m: the tokens change
        assert not torch.allclose(a, lifted(geo))
    with pytest.raises(ValueError, match="lift maps"):
        GeoObjectTokens(2, 4, 16, 4, ObjectHead(16, 4), lift=lift)
