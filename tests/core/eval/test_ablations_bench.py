"""benchmarks/bench_ablations.py: each arm changes what it names and nothing else (the fusion-path
corruption leaves the object tokens' input clean, the all-VGGT one does not, the pinned gate
changes the actions), and the closed-loop run writes one row per arm and resumes."""
from __future__ import annotations

import json
import shutil

import pytest
import torch

pytestmark = pytest.mark.slow

TASK = "carrot_on_plate"


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_ablations")


@pytest.fixture
def ckpt(tmp_path, tiny_vggt_dir):
    """A random-init tiny gated policy with object tokens (the tiny preset's), saved with stored
    sampling settings, as `mix3d set-sampling` leaves a tuned checkpoint."""
    from mix3d_core.policy import PolicyConfig, VLAPolicy
    from mix3d_core.policy.checkpoint import set_sampling

    torch.manual_seed(0)
    d = tiny_vggt_dir(tmp_path)
    path = tmp_path / "ckpt"
    VLAPolicy(PolicyConfig.tiny(vggt_path=str(d), image_size=112, expert_kw={"horizon": 8})).save_pretrained(str(path))
    set_sampling(path, noise_scale=0.0, execute_steps=4)
    return path


def _inputs(bench, ckpt, arm):
    """(actions, the object tokens' VGGT input, the fusion's projected input) under `arm`."""
    from mix3d_core.policy import VLAPolicy

    torch.manual_seed(0)
    vla = VLAPolicy.from_pretrained(ckpt)
    if arm != "clean":
        bench.apply_arm(vla, arm)
    seen = {}
    vla.geo_objects.register_forward_hook(lambda m, a, o: seen.setdefault("objects", a[0].clone()))
    vla.fusion.w_proj.register_forward_hook(lambda m, a, o: seen.setdefault("fusion", a[0].clone()))
    g = torch.Generator().manual_seed(1)
    obs = {"images": torch.rand(1, 2, 3, 112, 112, generator=g), "instruction": ["put the carrot on the plate"],
           "state": torch.rand(1, 8, generator=g)}
    actions = vla.sample_actions(obs, noise=torch.randn(1, 8, 7, generator=g))
    return actions, seen["objects"], seen["fusion"]


def test_each_arm_reaches_only_what_it_names(bench, ckpt):
    a0, obj0, fus0 = _inputs(bench, ckpt, "clean")
    for arm in ("fusion:zero", "fusion:noise", "fusion:shuffle"):
        a, obj, fus = _inputs(bench, ckpt, arm)
        assert torch.equal(obj, obj0), arm  # the object head still reads the clean tokens
        assert not torch.equal(fus, fus0) and not torch.equal(a, a0), arm
    a, obj, fus = _inputs(bench, ckpt, "all:zero")
    assert torch.equal(obj, torch.zeros_like(obj0)) and not torch.equal(fus, fus0)
    for arm in ("gate:0", "gate:1"):
        a, obj, fus = _inputs(bench, ckpt, arm)
        assert torch.equal(obj, obj0) and torch.equal(fus, fus0)  # the same inputs, another blend
        assert not torch.equal(a, a0), arm
    with pytest.raises(SystemExit, match="unknown arm"):
        bench.parse_arm("fusion:blur")


def test_closed_loop_rows_and_resume(bench, ckpt, tmp_path):
    args = ["--ckpt", str(ckpt), "--arms", "gate:1", "clean", "--tasks", TASK, "--episodes", "1",
            "--work", str(tmp_path / "work"), "--out", str(tmp_path / "abl.json")]
    assert bench.main(args) == 0
    r = json.loads((tmp_path / "abl.json").read_text())
    assert r["arms_done"] == ["gate:1", "clean"] and r["seed_base"] == 1_000_000
    for arm, row in r["arms"].items():
        t = row["tasks"][TASK]
        assert t["episodes"] == 1 and 0 <= t["ci95"][0] <= t["success_rate"] <= t["ci95"][1] <= 1
        assert row["mean_latency_ms"] > 0 and row["execution"]["execute_steps"] == 4  # the stored k
        assert row["sampling"]["noise_scale"] == 0.0
    assert "minus_clean" in r["arms"]["gate:1"] and "minus_clean" not in r["arms"]["clean"]
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "work").rglob("eval.json")}
    assert len(stamps) == 2
    assert bench.main(args) == 0  # nothing is rerun
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "work").rglob("eval.json")} == stamps
    # a later session without the work folder takes the arms from the results file
    shutil.rmtree(tmp_path / "work")
    assert bench.main(args) == 0
    assert not (tmp_path / "work").exists()
    assert json.loads((tmp_path / "abl.json").read_text())["arms"] == r["arms"]
    with pytest.raises(SystemExit, match="another checkpoint or other seeds"):
        bench.main([*args, "--episodes", "2"])
    w2 = ["--ckpt", str(ckpt), "--arms", "clean", "--tasks", TASK, "--work", str(tmp_path / "w2")]
    assert bench.main([*w2, "--episodes", "1"]) == 0
    with pytest.raises(SystemExit, match="other seeds"):
        bench.main([*w2, "--episodes", "2"])
