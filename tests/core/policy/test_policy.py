"""VLAPolicy on the real tiny VGGT + tiny Qwen3-VL: freezing, overfitting, determinism,
checkpoints, corruption ablation, stage split."""
from __future__ import annotations

import json

import pytest
import torch

from mix3d_core.policy import VLAPolicy

from tiny_policy_kit import H, make_batch, make_policy, obs_of, optimizer


def snapshot(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def changed(before: dict, module: torch.nn.Module) -> bool:
    return any(not torch.equal(before[k], v) for k, v in module.state_dict().items())


def test_vggt_stays_frozen_through_an_optimizer_step():
    policy = make_policy("gated")
    batch = make_batch()
    policy.fit_normalizers(batch["actions"], batch["state"])
    opt = optimizer(policy)
    before = {name: snapshot(getattr(policy, name)) for name in ("vggt", "fusion", "mllm", "expert")}
    policy.train()
    assert not policy.vggt.training and all(not m.training for m in policy.vggt.modules())
    assert all(not p.requires_grad for p in policy.vggt.parameters())
    loss = policy.compute_loss(batch)
    loss.backward()
    assert all(p.grad is None for p in policy.vggt.parameters())
    opt.step()
    assert not changed(before["vggt"], policy.vggt)
    for name in ("fusion", "mllm", "expert"):
        assert changed(before[name], getattr(policy, name)), f"{name} did not train"
    assert not policy.vggt.training


def test_trainable_vggt_gets_gradients():
    policy = make_policy("gated", vggt_trainable=True)
    policy.train()
    assert policy.vggt.training
    policy.compute_loss(make_batch()).backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.vggt.parameters())


def test_tiny_policy_overfits_a_fixed_batch():
    policy = make_policy("gated")
    batch = make_batch()
    policy.fit_normalizers(batch["actions"], batch["state"])
    noise = torch.randn(2, H, 7, generator=torch.Generator().manual_seed(7))
    opt = optimizer(policy, lr=1e-3)
    policy.train()

    def eval_loss() -> float:
        with torch.no_grad(), torch.random.fork_rng():
            torch.manual_seed(123)
            return sum(policy.compute_loss(batch, noise=noise).item() for _ in range(4)) / 4

    first = eval_loss()
    for _ in range(70):
        loss = policy.compute_loss(batch, noise=noise)
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = eval_loss()
    assert last * 10 <= first, (first, last)
    policy.eval()
    actions = policy.sample_actions(obs_of(batch), noise=noise)
    err = (actions - batch["actions"]).abs().mean() / batch["actions"].abs().mean()
    assert err < 0.25, float(err)


def test_same_noise_same_actions_and_noise_shape_checked():
    policy = make_policy("gated").eval()
    obs = obs_of(make_batch())
    noise = torch.randn(2, H, 7)
    a1 = policy.sample_actions(obs, noise=noise)
    a2 = policy.sample_actions(obs, noise=noise)
    assert a1.shape == (2, H, 7) and torch.equal(a1, a2)
    assert not torch.equal(policy.sample_actions(obs, noise=torch.randn(2, H, 7)), a1)
    with pytest.raises(ValueError, match="noise must be"):
        policy.sample_actions(obs, noise=torch.randn(2, H + 1, 7))


def test_encode_once_then_denoise_equals_sample_actions():
    policy = make_policy("gated").eval()
    obs = obs_of(make_batch())
    noise = torch.randn(2, H, 7)
    geo = policy.geometry(obs["images"])
    assert geo.shape == (2, 2 * 64, 128)  # 2 views x 8x8 patches, 2C = 128
    cond = policy.encode(obs, geo=geo)
    torch.testing.assert_close(policy.denoise(cond, obs["state"], noise, 4), policy.sample_actions(obs, noise=noise))


def test_save_load_round_trip_gives_identical_actions(tmp_path):
    policy = make_policy("gated")
    batch = make_batch()
    policy.fit_normalizers(batch["actions"], batch["state"])
    opt = optimizer(policy)
    policy.train()
    policy.compute_loss(batch).backward()
    opt.step()
    policy.eval()
    noise = torch.randn(2, H, 7)
    expected = policy.sample_actions(obs_of(batch), noise=noise)
    policy.save_pretrained(str(tmp_path / "ckpt"))
    names = {p.name for p in (tmp_path / "ckpt").iterdir()}
    assert {"model.safetensors", "config.json", "stats.json", "mllm"} <= names
    stats = json.loads((tmp_path / "ckpt" / "stats.json").read_text())
    assert stats["action"]["mode"] == "mean_std" and len(stats["action"]["scale"]) == 7
    loaded = VLAPolicy.from_pretrained(str(tmp_path / "ckpt"))
    assert loaded.config == policy.config
    assert torch.equal(loaded.sample_actions(obs_of(batch), noise=noise), expected)
    assert all(not p.requires_grad for p in loaded.vggt.parameters())


def test_from_pretrained_errors_name_the_directory(tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match="nope"):
        VLAPolicy.from_pretrained(str(missing))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "config.json").write_text("{not json")
    with pytest.raises(ValueError, match="bad"):
        VLAPolicy.from_pretrained(str(bad))
    # a complete config with only the fusion name wrong: the error names the value and the directory
    # (a config missing whole sections is rejected for that first: test_checkpoint_errors.py)
    from mix3d_core.policy import PolicyConfig

    cfg = {**PolicyConfig.tiny().to_dict(), "format": "mix3d-policy", "version": 1, "fusion": "zzz"}
    (bad / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="zzz") as info:
        VLAPolicy.from_pretrained(str(bad))
    assert str(bad) in str(info.value)
    (bad / "config.json").write_text(json.dumps({"format": "mix3d-policy", "version": 1, "fusion": "zzz"}))
    with pytest.raises(ValueError, match="lacks the section") as info:
        VLAPolicy.from_pretrained(str(bad))
    assert str(bad) in str(info.value)


@pytest.mark.parametrize("mode", ["zero", "noise"])
def test_corruption_changes_gated_actions_but_not_none(mode):
    obs = obs_of(make_batch())
    noise = torch.randn(2, H, 7)
    for fusion, should_change in (("gated", True), ("none", False)):
        policy = make_policy(fusion).eval()
        clean = policy.sample_actions(obs, noise=noise)
        policy.geo_corruption = mode
        corrupted = policy.sample_actions(obs, noise=noise)
        assert (not torch.equal(clean, corrupted)) == should_change, fusion


def test_none_policy_never_runs_vggt():
    policy = make_policy("none")
    calls = []
    policy.vggt.register_forward_hook(lambda *a: calls.append(1))
    policy.train()
    policy.compute_loss(make_batch())
    policy.eval()
    policy.sample_actions(obs_of(make_batch()))
    assert calls == []


def test_pi_style_policy_trains_and_samples():
    policy = make_policy("gated", style="pi", sparse_k=1)
    assert policy.config.cond_layers == 2 and sorted(policy.fusion.gates) == ["0"]
    policy.train()
    loss = policy.compute_loss(make_batch())
    assert torch.isfinite(loss)
    assert policy.eval().sample_actions(obs_of(make_batch())).shape == (2, H, 7)


def test_observation_errors_are_clear():
    policy = make_policy("none").eval()
    obs = obs_of(make_batch())
    with pytest.raises(KeyError, match="state"):
        policy.sample_actions({k: v for k, v in obs.items() if k != "state"})
    with pytest.raises(ValueError, match="views"):
        policy.sample_actions(obs | {"images": obs["images"][:, :1]})
