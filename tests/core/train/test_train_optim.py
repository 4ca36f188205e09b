"""LR groups and schedule, optimizer state without pickle, the global-batch sampler, DeepSpeed guard."""
from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from mix3d_core.train import distributed
from mix3d_core.train import state as train_state
from mix3d_core.train.optim import (ProgressLR, build_adamw, build_optimizer, build_scheduler, group_lrs,
                                    split_param_groups, warmup_cosine, warmup_cosine_fraction)


class _Policy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.mllm = nn.Sequential(nn.Linear(3, 4), nn.LayerNorm(4))
        self.fusion = nn.Linear(4, 4)
        self.expert = nn.Linear(4, 2)
        self.vggt = nn.Linear(3, 3).requires_grad_(False)


def test_warmup_then_cosine():
    f = [warmup_cosine(s, warmup_steps=4, total_steps=14, min_ratio=0.1) for s in range(16)]
    assert f[:4] == pytest.approx([0.25, 0.5, 0.75, 1.0])
    assert f[4] == pytest.approx(1.0) and f[9] == pytest.approx(0.1 + 0.9 * 0.5)
    assert f[14] == pytest.approx(0.1) and f[15] == pytest.approx(0.1)
    assert all(a >= b for a, b in zip(f[4:], f[5:]))


def test_progress_schedule_is_the_step_schedules_cosine_on_a_fraction():
    """`ProgressLR` (the pretraining loops) scales every group's own LR by the warm-up + cosine of
    a run fraction, the same cosine as the trainer's step schedule."""
    model = nn.Linear(3, 2)
    opt = build_adamw([("a", [model.weight], 1e-3), ("b", [model.bias], 4e-3)], weight_decay=0.1,
                      betas=(0.9, 0.999), eps=1e-8)
    schedule = ProgressLR(opt, warmup_frac=0.2)
    assert schedule.set_progress(0.0) == pytest.approx(1e-3)  # the warm-up floor: the first step moves
    assert schedule.set_progress(0.1) == pytest.approx(0.5)
    assert schedule.set_progress(0.6) == pytest.approx(0.5)
    assert [g["lr"] for g in opt.param_groups] == pytest.approx([0.5e-3, 2e-3])
    assert schedule.set_progress(1.5) == pytest.approx(0.0, abs=1e-12)
    assert warmup_cosine_fraction(0.6, warmup_frac=0.2, min_ratio=0.1) == pytest.approx(
        warmup_cosine(60, warmup_steps=20, total_steps=100, min_ratio=0.1))
    with pytest.raises(ValueError, match="warmup_frac"):
        ProgressLR(opt, warmup_frac=1.0)


def test_adamw_spares_1d_parameters_from_decay_unless_asked():
    model = nn.Linear(3, 2)
    spared = build_adamw([("g", model.parameters(), 1e-3)], weight_decay=0.1, betas=(0.9, 0.95), eps=1e-8)
    assert [(g["name"], g["weight_decay"], len(g["params"])) for g in spared.param_groups] == [
        ("g", 0.1, 1), ("g_nd", 0.0, 1)]
    decayed = build_adamw([("g", model.parameters(), 1e-3)], weight_decay=0.1, betas=(0.9, 0.95), eps=1e-8,
                          decay_1d=True)
    assert [(g["name"], g["weight_decay"], len(g["params"])) for g in decayed.param_groups] == [("g", 0.1, 2)]
    with pytest.raises(ValueError, match="no parameters"):
        build_adamw([("empty", [], 1e-3)], weight_decay=0.0, betas=(0.9, 0.95), eps=1e-8)


def test_param_groups_split_mllm_from_expert_and_fusion():
    p = _Policy()
    groups = split_param_groups(p)
    assert {id(x) for x in groups.mllm} == {id(x) for x in p.mllm.parameters()}
    assert {id(x) for x in groups.expert} == {id(x) for x in [*p.fusion.parameters(), *p.expert.parameters()]}
    assert groups.frozen == sum(x.numel() for x in p.vggt.parameters())
    opt = build_optimizer(p, lr_mllm=1e-5, lr_expert=1e-4, weight_decay=0.1, betas=(0.9, 0.95), eps=1e-8)
    assert group_lrs(opt) == {"mllm": 1e-5, "expert": 1e-4}
    assert {g["weight_decay"] for g in opt.param_groups if g["name"].endswith("_nd")} == {0.0}
    p.vggt.weight.requires_grad_(True)
    with pytest.raises(ValueError, match="vggt.*frozen.*weight"):
        split_param_groups(p)


def test_optimizer_and_schedule_state_round_trip(tmp_path):
    torch.manual_seed(0)
    p = _Policy()
    opt = build_optimizer(p, lr_mllm=1e-3, lr_expert=1e-2, weight_decay=0.0, betas=(0.9, 0.95), eps=1e-8)
    sched = build_scheduler(opt, warmup_steps=2, total_steps=10, min_ratio=0.0)
    for _ in range(3):
        p.expert(p.fusion(p.mllm(torch.randn(5, 3)))).square().mean().backward()
        opt.step(), sched.step(), opt.zero_grad()
    train_state.save_state(tmp_path, optimizer=opt, scheduler=sched, meta={"step": 3})
    assert not list(tmp_path.glob("*.pt")) and not list(tmp_path.glob("*.pkl"))
    q = _Policy()
    q.load_state_dict(p.state_dict())
    opt2 = build_optimizer(q, lr_mllm=1e-3, lr_expert=1e-2, weight_decay=0.0, betas=(0.9, 0.95), eps=1e-8)
    sched2 = build_scheduler(opt2, warmup_steps=2, total_steps=10, min_ratio=0.0)
    assert train_state.load_state(tmp_path, optimizer=opt2, scheduler=sched2)["step"] == 3
    assert group_lrs(opt2) == pytest.approx(group_lrs(opt))
    x = torch.randn(5, 3)
    for mod, o, s in ((p, opt, sched), (q, opt2, sched2)):
        mod.expert(mod.fusion(mod.mllm(x))).square().mean().backward()
        o.step(), s.step()
    for a, b in zip(p.parameters(), q.parameters()):
        assert torch.allclose(a, b, atol=1e-7)  # same moments -> same next update
    assert group_lrs(opt2) == pytest.approx(group_lrs(opt))
    with pytest.raises(FileNotFoundError, match="no trainer state"):
        train_state.load_state(tmp_path / "nope", optimizer=None, scheduler=None)


def _take(it, n):
    return [next(it) for _ in range(n)]


def test_global_batch_sampler_shards_exactly_and_resumes():
    single = _take(iter(distributed.GlobalBatchSampler(10, batch_size=4, seed=3)), 4 * 5)  # 2.5 epochs of batches
    ranks = [_take(iter(distributed.GlobalBatchSampler(10, batch_size=2, rank=r, world_size=2, seed=3)), 2 * 5)
             for r in range(2)]
    for k in range(5):  # global batch k = rank 0's block + rank 1's block
        assert single[4 * k:4 * k + 4] == ranks[0][2 * k:2 * k + 2] + ranks[1][2 * k:2 * k + 2]
    assert len(set(single[:8])) == 8  # an epoch never repeats a sample
    resumed = _take(iter(distributed.GlobalBatchSampler(10, batch_size=4, seed=3, start_batch=3)), 8)
    assert resumed == single[12:20]
    with pytest.raises(ValueError, match="fewer than one global batch"):
        distributed.GlobalBatchSampler(3, batch_size=2, world_size=2)


def test_deepspeed_requested_without_package_is_a_clear_error(monkeypatch, tmp_path):
    import builtins

    real_import = builtins.__import__

    def no_deepspeed(name, *a, **k):
        if name == "deepspeed":
            raise ImportError("No module named 'deepspeed'")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", no_deepspeed)
    with pytest.raises(RuntimeError, match="deepspeed.*not installed"):
        distributed.setup("deepspeed")
    cfg = distributed.load_deepspeed_config(str(_repo_ds_config()), batch_size=16, world_size=8, grad_clip=1.0,
                                  bf16=True)
    assert cfg["zero_optimization"]["stage"] == 2 and cfg["train_batch_size"] == 128
    assert math.isclose(cfg["gradient_clipping"], 1.0)


def _repo_ds_config():
    from pathlib import Path

    return Path(__file__).resolve().parents[3] / "docs" / "deepspeed_zero2.json"
