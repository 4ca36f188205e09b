"""Object shape tokens (PolicyConfig.geo_objects_shape): the mask's image orientation, the lift's
derivative that carries it onto the table, and their zero-start place in the object tokens."""
from __future__ import annotations

import math

import pytest
import torch

from mix3d_core.models.object_tokens import GeoObjectTokens, lifted_axis, mask_shape
from mix3d_core.models.vggt.object_head import ObjectHead
from mix3d_core.models.vggt.object_lift import ObjectLift
from mix3d_core.policy import PolicyConfig, VLAPolicy

G = 8


def _mask(cells: list[tuple[int, int]]) -> torch.Tensor:
    """Mask logits [1, 1, G*G, 1]: +30 on the (row, column) cells, -30 elsewhere."""
    m = torch.full((1, 1, G * G, 1), -30.0)
    for r, c in cells:
        m[0, 0, r * G + c, 0] = 30.0
    return m


def _read(shape: torch.Tensor) -> list[float]:
    return shape[0, 0, 0].tolist()  # [4] of the one view and object


def test_a_bar_along_u_a_diagonal_bar_and_a_square_read_as_their_orientations():
    along_u = _read(mask_shape(_mask([(3, c) for c in range(1, 7)]), G))  # [4]
    assert along_u[2] == pytest.approx(35 / 37, abs=1e-4)  # variances 35 + 1 and 0 + 1, in patch-squares / 12
    assert along_u[0] == pytest.approx(along_u[2], abs=1e-4)
    assert along_u[1] == pytest.approx(0.0, abs=1e-4)
    along_v = _read(mask_shape(_mask([(r, 2) for r in range(1, 7)]), G))
    assert along_v[0] == pytest.approx(-along_v[2], abs=1e-4)  # t = 90 degrees: cos 2t = -1
    diagonal = _read(mask_shape(_mask([(i, i) for i in range(1, 7)]), G))  # v down: t = +45 degrees
    assert diagonal[1] == pytest.approx(diagonal[2], abs=1e-4) and diagonal[0] == pytest.approx(0.0, abs=1e-4)
    square = _read(mask_shape(_mask([(r, c) for r in (2, 3, 4) for c in (2, 3, 4)]), G))
    assert square[2] < 1e-3  # round: no orientation
    # the size term grows with the blob: log of the RMS extent
    small = _read(mask_shape(_mask([(3, c) for c in range(2, 5)]), G))
    assert small[3] < along_u[3]


def test_a_mask_nowhere_in_view_or_on_one_patch_gives_bounded_features():
    """Parked objects have no mask anywhere; sigmoid(-30) ** 4 underflows to zero on every patch.
    The features stay finite and in range (unbounded ones gave the shape encoder gradient norms in
    the hundreds), and a one-patch mask has a patch's size and no orientation."""
    nowhere = mask_shape(torch.full((2, 2, G * G, 3), -30.0), G)
    assert torch.isfinite(nowhere).all() and nowhere[..., :3].abs().max() < 1e-5
    one = _read(mask_shape(_mask([(4, 4)]), G))
    assert one[:3] == pytest.approx([0.0, 0.0, 0.0], abs=1e-5)
    assert one[3] == pytest.approx(0.5 * math.log(2 / (12 * G * G)), abs=1e-4)
    wild = mask_shape(torch.randn(4, 2, G * G, 3) * 50, G)
    assert wild[..., :3].abs().max() <= 1.0 + 1e-5


def test_the_power_keeps_faint_background_from_rounding_the_moments():
    m = _mask([(3, c) for c in range(1, 7)])
    m[m < 0] = -3.0  # every background patch at sigmoid(-3) = 5%
    assert mask_shape(m, G, power=1.0)[0, 0, 0, 2] < 0.5 < mask_shape(m, G)[0, 0, 0, 2]


def _affine_lift(rotation: float) -> ObjectLift:
    """A lift whose world x/y is the image (u, v) turned by `rotation` (and z constant)."""
    w = torch.zeros(1, 6, 3)
    c, s = math.cos(rotation), math.sin(rotation)
    w[0, 1, :2] = torch.tensor([c, s])  # d/du
    w[0, 2, :2] = torch.tensor([-s, c])  # d/dv
    w[0, 0, 2] = 0.02
    return ObjectLift(w, torch.ones(1, dtype=torch.bool), torch.zeros(3), torch.ones(3))


def test_the_lifts_derivative_is_its_rate_of_change_and_zero_for_an_unfitted_object():
    torch.manual_seed(0)
    lift = ObjectLift(torch.randn(2, 6, 3), torch.tensor([True, False]), torch.zeros(3), torch.ones(3))
    uv, d = torch.rand(3, 2, 2), torch.randn(3, 2, 2)
    eps = 1e-3
    numeric = (lift(uv + eps * d) - lift(uv - eps * d)) / (2 * eps)  # exact for a quadratic, up to rounding
    got = lift.derivative(uv, d)
    assert torch.allclose(got[:, 0], numeric[:, 0], atol=1e-3)
    assert torch.equal(got[:, 1], torch.zeros(3, 3))


@pytest.mark.parametrize("rotation", [0.0, 0.6, -1.2])
def test_lifted_axis_turns_the_image_axis_by_the_lifts_rotation(rotation):
    shape = mask_shape(_mask([(3, c) for c in range(1, 7)]), G)[:, 0]  # [1, 1, 4]: axis along u
    axis = lifted_axis(_affine_lift(rotation), torch.full((1, 1, 2), 0.5), shape)[0, 0]  # [2]
    a = float(shape[0, 0, 2])
    assert axis.tolist() == pytest.approx([a * math.cos(2 * rotation), a * math.sin(2 * rotation)], abs=1e-4)


def test_shape_tokens_start_as_the_plain_ones_then_follow_the_masks_orientation():
    torch.manual_seed(0)
    head = ObjectHead(16, 3)
    plain = GeoObjectTokens(2, 4, 16, 3, head)
    shaped = GeoObjectTokens(2, 4, 16, 3, head, shape=True)
    missing, unexpected = shaped.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and {k.split(".")[0] for k in missing} == {"shape_encode"}
    geo = torch.randn(2, 2 * 16, 16)
    with torch.no_grad():
        assert torch.equal(shaped(geo), plain(geo))  # a warm start changes nothing
        torch.nn.init.normal_(shaped.shape_encode[2].weight)  # as training would move it
        a = shaped(geo)
        assert not torch.allclose(a, plain(geo))
        # what the shape encoder adds depends on how the mask lies: transposing each view's patches
        # (a turned mask) changes the added part, not only the plain tokens
        turned = geo.reshape(2, 2, 4, 4, 16).transpose(2, 3).reshape(2, 32, 16)
        assert not torch.allclose(shaped(turned) - plain(turned), a - plain(geo))


def test_the_field_defaults_off_for_old_configs_and_the_tiny_preset():
    assert PolicyConfig.tiny().geo_objects_shape is False
    cfg = PolicyConfig.from_dict({**PolicyConfig.tiny().to_dict(), "geo_objects_shape": True})
    assert cfg.geo_objects_shape is True
    old = PolicyConfig.tiny().to_dict()
    old.pop("geo_objects_shape")
    assert PolicyConfig.from_dict(old).geo_objects_shape is False


def test_a_policy_with_shape_tokens_saves_and_loads_them(tmp_path, tiny_vggt_dir):
    """The shape encoder is part of the policy's trainable weights and survives a save and load."""
    d = tiny_vggt_dir(tmp_path)
    torch.manual_seed(0)
    pol = VLAPolicy(PolicyConfig.tiny(vggt_path=str(d), image_size=112, geo_objects_shape=True,
                                      expert_kw={"horizon": 4}))
    enc = pol.geo_objects.shape_encode
    assert enc is not None and all(any(p is q for q in pol.trainable_parameters()) for p in enc.parameters())
    with torch.no_grad():
        torch.nn.init.normal_(enc[2].weight)  # trained weights, not the zero start
    pol.save_pretrained(tmp_path / "ckpt")
    again = VLAPolicy.from_pretrained(str(tmp_path / "ckpt"))
    assert again.config.geo_objects_shape and torch.equal(again.geo_objects.shape_encode[2].weight, enc[2].weight)
    obs = {"images": torch.rand(1, 2, 3, 112, 112), "instruction": ["put the carrot on the plate"],
           "state": torch.zeros(1, 8)}
    noise = torch.randn(1, 4, 7)
    assert torch.allclose(again.sample_actions(obs, noise=noise), pol.sample_actions(obs, noise=noise), atol=1e-5)
