"""Stage-selective construction (policy/parts.py): a policy loaded for one stage of the split
graph holds only that stage's parts, reads only their tensors, and computes bit for bit what the
whole policy computes."""
from __future__ import annotations

import json

import pytest
import torch

from mix3d_core.policy import PolicyConfig, VLAPolicy
from mix3d_core.policy.checkpoint import read_mllm_dims
from mix3d_core.policy.parts import PARTS, MLLMDims, part_of, stage_parts

from tiny_policy_kit import H, make_batch, make_policy, obs_of

MODULES = {"vggt": ("vggt",), "mllm": ("mllm",), "fusion": ("fusion", "geo_position", "geo_objects"), "expert": ("expert",)}


def _saved(tmp_path, fusion: str, **kw):
    policy = make_policy(fusion, **kw).eval()
    obj = policy.geo_objects
    if obj is not None and obj.lift is not None:
        # a fitted-looking lift and a trained encoder (a fresh one is zero, and without a VGGT
        # path the lift is unfitted): the stages must carry both, or their outputs differ
        with torch.no_grad():
            obj.lift.weights.normal_()
            torch.nn.init.normal_(obj.lift_encode[2].weight)
    batch = make_batch()
    policy.fit_normalizers(batch["actions"], batch["state"])
    path = str(tmp_path / fusion)
    policy.save_pretrained(path)
    return VLAPolicy.from_pretrained(path), path, batch


def _same(a, b) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and torch.equal(a, b))


# gated: the default (VGGT tokens + position code into cross-attention, object tokens with the
# object lift as the expert's second context); ae_fusion: a second
# context for the expert; tokens3d: hooks inside the MLLM and no VGGT at inference; pi style:
# one conditioning entry per MLLM layer
@pytest.mark.slow
@pytest.mark.parametrize("fusion, kw", [("gated", {"geo_position": "sincos"}), ("ae_fusion", {}),
                                        ("tokens3d", {}), ("gated", {"style": "pi"})])
def test_each_stage_computes_what_the_whole_policy_computes(tmp_path, fusion, kw):
    full, path, batch = _saved(tmp_path, fusion, **kw)
    obs = obs_of(batch)
    noise = torch.randn(2, H, 7, generator=torch.Generator().manual_seed(5))
    geo_stage, enc_stage, act_stage = (VLAPolicy.from_pretrained(path, parts=stage_parts(s))
                                       for s in ("geometry", "encoder", "action"))

    assert geo_stage.needs_geometry() == full.needs_geometry() == (fusion != "tokens3d")
    geo = geo_stage.geometry(obs["images"])
    want_geo = full.geometry(obs["images"])
    assert _same(geo, want_geo)
    cond, want = enc_stage.encode(obs, geo=geo), full.encode(obs, geo=want_geo)
    assert len(cond.tokens) == len(want.tokens) == full.config.cond_layers
    for got, exp in zip(cond.tokens + cond.mask, want.tokens + want.mask):
        assert torch.equal(got, exp)
    # a second context: AE-Fusion's geometry, and the object tokens where the scheme reads VGGT
    assert (cond.extra is None) == (fusion != "ae_fusion" and not full.config.object_tokens_used())
    assert _same(cond.extra, want.extra) and _same(cond.extra_mask, want.extra_mask)
    actions = act_stage.denoise(cond, obs["state"], noise)
    assert torch.equal(actions, full.denoise(want, obs["state"], noise))
    assert torch.equal(actions, full.sample_actions(obs, noise=noise))


@pytest.mark.slow
def test_a_stage_holds_and_reads_only_its_parts(tmp_path):
    full, path, _ = _saved(tmp_path, "gated", geo_position="sincos")
    assert full.parts == set(PARTS)
    for stage in ("geometry", "encoder", "action"):
        policy = VLAPolicy.from_pretrained(path, parts=stage_parts(stage))
        held = {m for p in stage_parts(stage) for m in MODULES[p]}
        for name in (m for ms in MODULES.values() for m in ms):
            assert (getattr(policy, name) is not None) == (name in held), (stage, name)
        # every tensor it holds is the whole policy's, and it holds no other part's
        want = full.state_dict()
        got = policy.state_dict()
        assert got and all(part_of(k) in stage_parts(stage) | {None} for k in got)
        assert all(torch.equal(v, want[k]) for k, v in got.items())
        assert torch.equal(policy.action_norm.scale, full.action_norm.scale)
        assert policy.device == torch.device("cpu")
    assert part_of("geo_position.view") == "fusion" and part_of("action_norm.offset") is None


def test_mllm_dims_come_from_the_saved_transformers_config(tmp_path):
    full, path, _ = _saved(tmp_path, "gated")
    dims = read_mllm_dims(path)
    assert dims == MLLMDims(full.mllm.hidden_size, full.mllm.num_hidden_layers) == MLLMDims(128, 2)
    cfg = tmp_path / "gated" / "mllm" / "config.json"
    raw = json.loads(cfg.read_text())
    text = raw.pop("text_config")  # a save that kept the decoder's dims at top level
    cfg.write_text(json.dumps(raw | {"hidden_size": text["hidden_size"], "num_hidden_layers": 3}))
    assert read_mllm_dims(path) == MLLMDims(128, 3)
    cfg.write_text(json.dumps({"model_type": "qwen3_vl"}))
    with pytest.raises(ValueError, match="hidden_size"):
        read_mllm_dims(path)
    # the action stage checks the expert against those dims: a wider MLLM does not fit it
    cfg.write_text(json.dumps(raw | {"text_config": text | {"hidden_size": 256}}))
    with pytest.raises(ValueError, match="cond_dim"):
        VLAPolicy.from_pretrained(path, parts=stage_parts("action"))


def test_parts_are_checked():
    cfg = PolicyConfig.tiny()
    with pytest.raises(ValueError, match="mllm_dims"):
        VLAPolicy(cfg, parts={"expert"})
    with pytest.raises(ValueError, match="subset"):
        VLAPolicy(cfg, parts={"expert", "decoder"}, mllm_dims=MLLMDims(128, 2))
    with pytest.raises(ValueError, match="stage must be"):
        stage_parts("camera")
    # pi style conditions on 4 layers: an MLLM of 2 cannot feed it, whether built or described
    pi = PolicyConfig.tiny(style="pi", expert_kw={"num_layers": 4})
    with pytest.raises(ValueError, match="only 2 layers"):
        VLAPolicy(pi, parts={"expert"}, mllm_dims=MLLMDims(128, 2))
    assert VLAPolicy(pi, parts={"expert"}, mllm_dims=MLLMDims(128, 4)).mllm is None
