"""Frozen backbones read from a policy checkpoint (mix3d_core.policy.frozen_source): `vggt_path` may
name a trained policy's directory instead of the `pretrain-geometry` directory it was built from."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.data.feature_cache import feature_hash
from mix3d_core.policy import PolicyConfig, VLAPolicy
from mix3d_core.policy.frozen_source import is_policy_checkpoint
from mix3d_core.train.warm_start import FROZEN_PREFIXES


def _cfg(d, **kw):
    return PolicyConfig.tiny(vggt_path=str(d), image_size=112, expert_kw={"horizon": 4}, **kw)


def test_a_policy_built_on_a_checkpoint_has_the_frozen_tensors_of_the_pretrain_dir(tmp_path, tiny_vggt_dir):
    """The aggregator, object head and lift loaded from the policy checkpoint equal those the
    checkpoint was built from (and so the VGGT feature-cache hash is the same)."""
    d = tiny_vggt_dir(tmp_path)
    torch.manual_seed(0)
    src = VLAPolicy(_cfg(d, geo_objects_lift=True))
    with torch.no_grad():  # frozen weights unlike a fresh init, so a skipped load would show
        for k, t in src.state_dict().items():
            if k.startswith(FROZEN_PREFIXES) and t.is_floating_point():
                t.add_(0.01 * torch.randn_like(t).abs())  # keeps the lift's spread positive
    src.save_pretrained(tmp_path / "ckpt")
    assert is_policy_checkpoint(tmp_path / "ckpt") and not is_policy_checkpoint(d)
    torch.manual_seed(1)
    new = VLAPolicy(_cfg(tmp_path / "ckpt", geo_objects_lift=True))
    a, b = src.state_dict(), new.state_dict()
    frozen = [k for k in a if k.startswith(FROZEN_PREFIXES)]
    assert any(k.startswith("geo_objects.lift.") for k in frozen)
    assert any(k.startswith("geo_objects.head.") for k in frozen)
    for k in frozen:
        torch.testing.assert_close(b[k], a[k], rtol=0, atol=0, msg=k)
    assert feature_hash(new, "vggt")[0] == feature_hash(src, "vggt")[0]
    fresh = VLAPolicy(_cfg(d, geo_objects_lift=True))  # the unperturbed pretrain dir: another hash
    assert feature_hash(fresh, "vggt")[0] != feature_hash(src, "vggt")[0]


def test_a_checkpoint_whose_scheme_runs_no_vggt_is_refused_by_name(tmp_path, tiny_vggt_dir):
    """A `none` policy carries an unused stand-in VGGT in its weights: it is no source of one."""
    d = tiny_vggt_dir(tmp_path)
    VLAPolicy(_cfg(d, fusion="none")).save_pretrained(tmp_path / "none")  # its VGGT: an unused stand-in
    with pytest.raises(FileNotFoundError, match="holds no VGGT aggregator: its scheme .none. runs no VGGT"):
        VLAPolicy(_cfg(tmp_path / "none"))
