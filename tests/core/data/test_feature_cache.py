"""Frozen-feature cache: cached == recomputed (fp16 tolerance), hashes invalidate, cached loss ==
uncached loss, frozen MLLM stays fixed. Tiny policy at 56 px on synthetic bags (fast, CPU).

Tolerance (documented in mix3d_core.data.feature_cache): per tensor,
max |cached - fresh| <= TOLERANCE (1e-3) * max |fresh|, from fp16 storage (2^-11 relative).
"""
from __future__ import annotations

import pytest
import torch

from mix3d_core.data import BagDataset, collate, synthetic
from mix3d_core.data import feature_cache
from mix3d_core.data.feature_cache_build import build_feature_cache, dataset_config
from mix3d_core.data.feature_cache_data import collate_cached, open_feature_cache, training_kinds
from mix3d_core.policy import PolicyConfig, VLAPolicy

SIZE = 56


pytestmark = pytest.mark.usefixtures("one_thread")


def make_policy(fusion="gated", seed=0, **kw) -> VLAPolicy:
    torch.manual_seed(seed)
    kw.setdefault("image_size", SIZE)
    return VLAPolicy(PolicyConfig.tiny(fusion=fusion, expert_kw={"horizon": 4}, **kw))


@pytest.fixture(scope="module")
def policy():
    return make_policy()


@pytest.fixture
def bags(tmp_path):
    root = tmp_path / "bags"
    for i, instr in enumerate(["pick up the red cube", "open the top drawer of the cabinet", "push"]):
        synthetic.write_episode(root, f"ep{i}", steps=4 + i, hw=(48, 64), seed=i, instruction=instr)
    return root


def split(policy, bags):
    ds = BagDataset(bags, dataset_config(policy))
    return ds.split(0.34, seed=0)


def close(cached: torch.Tensor, fresh: torch.Tensor) -> None:
    err = float((cached.float() - fresh.float()).abs().max())
    assert err <= feature_cache.TOLERANCE * float(fresh.abs().max()), err


def test_cached_vggt_tokens_equal_recomputed(policy, bags):
    rep = build_feature_cache(policy, bags, kinds=["vggt"], batch_size=3)
    assert rep["built"] == 3 and rep["frames_built"] == 4 + 5 + 6
    tr, va = split(policy, bags)
    train, _ = open_feature_cache(policy, tr, va, freeze_mllm=False)
    samples = [train[i] for i in range(len(train))]
    assert all("images" in s for s in samples)  # the MLLM still runs on them
    batch = collate_cached(samples)
    policy.train()
    fresh = policy.geometry(batch["images"])  # [B, V*P, 2C]
    assert batch["geo"].dtype == torch.float16 and batch["geo"].shape == fresh.shape
    close(batch["geo"], fresh)


@pytest.mark.parametrize("style", ["groot", "pi"])
def test_cached_mllm_states_equal_recomputed(bags, style):
    pol = make_policy(style=style)
    build_feature_cache(pol, bags, kinds=["mllm"], batch_size=4)
    tr, va = split(pol, bags)
    train, _ = open_feature_cache(pol, tr, va, freeze_mllm=True)
    samples = [train[i] for i in range(len(train))]
    assert not any("images" in s for s in samples)  # nothing decoded: the cache replaces them
    batch = collate_cached(samples)
    uncached = collate([tr[i] for i in range(len(tr))])
    pol.eval()
    with torch.no_grad():
        out = pol.mllm.encode(uncached["images"], uncached["instruction"], num_layers=pol.config.cond_layers)
    N = pol.config.cond_layers
    assert batch["mllm_layers"].shape == (len(tr), N, *out.hidden.shape[1:])  # [B, N, L, D]
    assert torch.equal(batch["mllm_mask"], out.mask)
    assert torch.equal(batch["mllm_visual_mask"], out.visual_mask)
    m = out.mask[..., None]
    for i in range(N):
        close(batch["mllm_layers"][:, i] * m, out.layers[i] * m)
    assert (batch["mllm_num_views"], batch["mllm_visual_grid"]) == (out.num_views, out.visual_grid)


def test_hash_changes_and_stale_cache_is_refused_then_rebuilt(bags):
    pol = make_policy()
    build_feature_cache(pol, bags, kinds=["vggt", "mllm"])
    h_vggt, h_mllm = feature_cache.feature_hash(pol, "vggt")[0], feature_cache.feature_hash(pol, "mllm")[0]
    tr, va = split(pol, bags)
    open_feature_cache(pol, tr, va, freeze_mllm=True)  # matching cache: accepted

    with torch.no_grad():  # a different VGGT checkpoint
        next(iter(pol.vggt.aggregator.parameters())).add_(1e-3)
    assert feature_cache.feature_hash(pol, "vggt")[0] != h_vggt and feature_cache.feature_hash(pol, "mllm")[0] == h_mllm
    with pytest.raises(feature_cache.FeatureCacheError) as exc:
        open_feature_cache(pol, tr, va, freeze_mllm=True)
    msg = str(exc.value)
    assert h_vggt in msg and feature_cache.feature_hash(pol, "vggt")[0] in msg
    assert "rebuild_feature_cache=true" in msg and "weights" in msg
    train, _ = open_feature_cache(pol, tr, va, freeze_mllm=True, rebuild=True)
    close(collate_cached([train[0]])["geo"], pol.geometry(collate([tr[0]])["images"]))

    other = make_policy(image_size=70)  # a preprocessing change: same weights, new image size
    assert feature_cache.feature_hash(other, "vggt")[0] != feature_cache.feature_hash(make_policy(), "vggt")[0]
    tr2, va2 = BagDataset(bags, dataset_config(other)).split(0.34, seed=0)
    with pytest.raises(feature_cache.FeatureCacheError, match="frames.image_size"):
        open_feature_cache(other, tr2, va2, freeze_mllm=True)

    with torch.no_grad():  # a different MLLM
        next(iter(pol.mllm.parameters())).mul_(1.01)
    assert feature_cache.feature_hash(pol, "mllm")[0] != h_mllm
    with pytest.raises(feature_cache.FeatureCacheError, match="mllm feature cache"):
        open_feature_cache(pol, tr, va, freeze_mllm=True)


@pytest.mark.parametrize("kinds", [("vggt",), ("vggt", "mllm")])
def test_cached_loss_equals_uncached_loss(policy, bags, kinds):
    build_feature_cache(policy, bags, kinds=kinds)
    tr, va = split(policy, bags)
    train, _ = open_feature_cache(policy, tr, va, freeze_mllm="mllm" in kinds)
    idx = range(len(tr))
    cached, plain = collate_cached([train[i] for i in idx]), collate([tr[i] for i in idx])
    assert ("images" in cached) == (kinds == ("vggt",))
    g = torch.Generator().manual_seed(0)
    noise = torch.randn(len(tr), 4, 7, generator=g)
    tau = torch.rand(len(tr), generator=g)
    policy.eval()  # dropout off, so the two forwards differ only by the cache
    with torch.no_grad():
        ref = policy.compute_loss(plain, noise=noise, tau=tau)
        got = policy.compute_loss(cached, noise=noise, tau=tau)
    assert float(got) == pytest.approx(float(ref), rel=1e-3)


def test_build_resumes_splits_and_is_atomic(policy, bags):
    a = build_feature_cache(policy, bags, kinds=["vggt"], shard=(0, 2))
    b = build_feature_cache(policy, bags, kinds=["vggt"], shard=(1, 2))
    assert (a["built"], b["built"]) == (2, 1)
    d = feature_cache.cache_dir(bags / feature_cache.CACHE_DIRNAME, "vggt", feature_cache.feature_hash(policy, "vggt")[0])
    (d / ".ep1.safetensors.123.tmp").write_bytes(b"half a shard")  # an interrupted writer
    (d / "ep2.safetensors").write_bytes(b"truncated")  # not a complete shard: rebuilt
    again = build_feature_cache(policy, bags, kinds=["vggt"])
    assert (again["built"], again["up_to_date"], again["unreadable"]) == (1, 2, 0)
    assert build_feature_cache(policy, bags, kinds=["vggt"], rebuild=True)["built"] == 3


def test_hook_fusions_refuse_the_mllm_cache():
    pol = make_policy("mid_layer")
    with pytest.raises(feature_cache.FeatureCacheError, match="cannot be cached"):
        training_kinds(pol, freeze_mllm=True)
    assert training_kinds(pol, freeze_mllm=False) == ("vggt",)
    assert feature_cache.applicable_kinds(make_policy("none")) == ("mllm",)
    with pytest.raises(feature_cache.FeatureCacheError, match="never runs VGGT"):
        feature_cache.check_kinds(make_policy("none"), ["vggt"])


def test_frozen_mllm_stays_fixed_while_the_expert_trains(bags, tmp_path):
    from mix3d_core.train.config import load_config
    from mix3d_core.train.trainer import Trainer

    pol = make_policy()
    tr, va = split(pol, bags)
    cfg = load_config("tiny", overrides=dict(out=str(tmp_path / "ck"), batch_size=4, num_workers=0,
                                             warmup_steps=0, freeze_mllm=True, feature_cache=True))
    train, val = open_feature_cache(pol, tr, va, freeze_mllm=True)
    trainer = Trainer(cfg, pol, train, val, collate_fn=collate_cached)
    assert "mllm" not in {g["name"].removesuffix("_nd") for g in trainer.optimizer.param_groups}
    mllm0 = {k: v.clone() for k, v in pol.mllm.state_dict().items()}
    expert0 = {k: v.clone() for k, v in pol.expert.state_dict().items()}
    trainer._train_mode()
    for step in range(3):
        trainer.train_step(collate_cached([train[(4 * step + j) % len(train)] for j in range(4)]))
    trainer.validate()
    assert not pol.mllm.training and pol.expert.training
    assert all(torch.equal(v, mllm0[k]) for k, v in pol.mllm.state_dict().items())
    assert any(not torch.equal(v, expert0[k]) for k, v in pol.expert.state_dict().items())
