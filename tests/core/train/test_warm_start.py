"""Warm start (mix3d_core.train.warm_start, `mix3d train --init-from`)."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.policy import PolicyConfig, VLAPolicy
from mix3d_core.train.config import ConfigError
from mix3d_core.train.warm_start import FROZEN_PREFIXES, warm_start


def _obs():
    return {"images": torch.rand(1, 2, 3, 112, 112), "instruction": ["put the carrot on the plate"],
            "state": torch.zeros(1, 8)}


def _cfg(d, **kw):
    return PolicyConfig.tiny(vggt_path=str(d), image_size=112, expert_kw={"horizon": 4}, **kw)


def test_a_policy_without_the_lift_warm_starts_one_with_it_unchanged(tmp_path, tiny_vggt_dir):
    """The checkpoint's weights all load; only the lift's encoder is fresh, and its zero last
    layer makes the warm-started policy sample exactly the checkpoint's actions."""
    d = tiny_vggt_dir(tmp_path)
    torch.manual_seed(0)
    old = VLAPolicy(_cfg(d, geo_objects_lift=False))
    with torch.no_grad():  # weights unlike any fresh init, so a load that skipped them would show
        for p in old.trainable_parameters():
            p.add_(0.05 * torch.randn_like(p))
    old.save_pretrained(tmp_path / "old")
    torch.manual_seed(1)
    new = VLAPolicy(_cfg(d, geo_objects_lift=True))
    obs, noise = _obs(), torch.randn(1, 4, 7)
    assert not torch.allclose(new.sample_actions(obs, noise=noise), old.sample_actions(obs, noise=noise))
    report = warm_start(new, tmp_path / "old", load_mllm=True)
    assert report["fresh"] and all(k.startswith("geo_objects.lift_encode.") for k in report["fresh"])
    assert set(report["loaded"]) == {k for k in old.state_dict() if not k.startswith(("mllm.",) + FROZEN_PREFIXES)}
    assert not report["frozen_differs"]
    torch.testing.assert_close(new.sample_actions(obs, noise=noise), old.sample_actions(obs, noise=noise))


def test_a_checkpoint_of_another_architecture_is_refused_by_name(tmp_path, tiny_vggt_dir):
    d = tiny_vggt_dir(tmp_path)
    VLAPolicy(_cfg(d)).save_pretrained(tmp_path / "wide")
    narrow = VLAPolicy(_cfg(d, geo_objects=0))  # no object tokens: their tensors have nowhere to go
    with pytest.raises(ConfigError, match=r"tensors this policy lacks \['expert\.blocks\.0\.extra_attn"):
        warm_start(narrow, tmp_path / "wide", load_mllm=False)
    with pytest.raises(ConfigError, match="init_from"):
        warm_start(narrow, tmp_path / "nowhere", load_mllm=False)
