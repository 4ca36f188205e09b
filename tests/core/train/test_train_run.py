"""A short tiny training run on synthetic episode bags (real policy, dataset and CLI)."""
from __future__ import annotations

import json

import pytest
import torch

from mix3d_core.cli.main import main as mix3d
from mix3d_core.train import state as train_state

pytestmark = pytest.mark.slow

COMMON = ["--set", "batch_size=4", "--set", "num_workers=1", "--set", "warmup_steps=4",
          "--set", "log_every=1", "--set", "val_every=10", "--set", "schedule_steps=20",
          "--set", "val_batches=3", "--set", "save_every=1000"]


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    from mix3d_core.data.synthetic import write_episode

    root = tmp_path_factory.mktemp("bags")
    for i in range(5):
        write_episode(root, f"ep{i}", steps=8, hw=(32, 32), seed=i)
    return root


def _train(bags, out, steps, *extra):
    rc = mix3d(["train", "--preset", "tiny", "--fusion", "gated", "--data", str(bags), "--out", str(out),
                "--max-steps", str(steps), *COMMON, *extra])
    assert rc == 0
    return json.loads((out / train_state.STATE_JSON).read_text())


def test_short_run_lowers_val_loss_and_resume_continues_schedule(bags, tmp_path):
    full = _train(bags, tmp_path / "full", 20)
    val = [r["val_total"] for r in full["val_history"]]
    assert [r["step"] for r in full["val_history"]] == [0, 10, 20]
    assert val[-1] < val[0], f"validation loss did not fall: {val}"
    assert (tmp_path / "full" / "loss_curve.png").stat().st_size > 1000
    assert {"action", "total"} <= set(full["history"][0])  # action loss logged on its own
    # the checkpoint names the episode seeds it was trained on (eval refuses to score on them)
    prov = json.loads((tmp_path / "full" / "training.json").read_text())
    assert prov["data_seeds"] == [0, 1, 2, 3, 4] and len(prov["episodes"]) == 5

    # interrupted at step 10, then resumed to 20: same step count and the same LR at every step
    part = _train(bags, tmp_path / "part", 10)
    assert part["step"] == 10
    resumed = _train(bags, tmp_path / "part", 20, "--resume")
    assert resumed["step"] == 20
    assert [r["step"] for r in resumed["history"]] == list(range(1, 21))
    for key in ("lr_mllm", "lr_expert"):
        assert [r[key] for r in resumed["history"]] == pytest.approx([r[key] for r in full["history"]])
    assert resumed["history"][9]["lr_expert"] > resumed["history"][19]["lr_expert"]  # cosine decays
    # same data order and noise after the restart: the resumed losses track the uninterrupted run
    assert [r["total"] for r in resumed["history"][10:]] == pytest.approx(
        [r["total"] for r in full["history"][10:]], rel=1e-3)

    # writing into a finished checkpoint without --resume is refused
    assert mix3d(["train", "--data", str(bags), "--out", str(tmp_path / "full"), "--max-steps", "2"]) == 2


def test_checkpoint_loads_and_reproduces_actions(bags, tmp_path, tiny_vggt_dir):
    from mix3d_core.data import collate
    from mix3d_core.policy import VLAPolicy
    from mix3d_core.train.config import load_config
    from mix3d_core.train.run import build_datasets, build_policy, fit_normalizers
    from mix3d_core.train.trainer import Trainer

    from mix3d_core.models.vggt import VGGT, VGGTConfig

    torch.manual_seed(1)
    vggt = VGGT(VGGTConfig.tiny())  # stands for a `mix3d pretrain-geometry` checkpoint
    # pretrain-geometry saves its object head and lift beside the VGGT; the tiny preset's object tokens read them
    tiny_vggt_dir(tmp_path, model=vggt)
    cfg = load_config("tiny", overrides={"data": str(bags), "out": str(tmp_path / "ck"), "max_steps": 3,
                                         "batch_size": 4, "num_workers": 0, "val_batches": 1,
                                         "vggt_checkpoint": str(tmp_path / "vggt")})
    policy = build_policy(cfg)
    ref = {k: v.clone() for k, v in vggt.aggregator.state_dict().items()}
    train_ds, val_ds = build_datasets(cfg, policy.config)
    assert set(e.instruction for e in val_ds.episodes) and not (
        {id(e) for e in val_ds.episodes} & {id(e) for e in train_ds.episodes})
    fit_normalizers(policy, train_ds)
    result = Trainer(cfg, policy, train_ds, val_ds, collate_fn=collate).fit()
    assert result.step == 3 and result.samples_per_s > 0
    # the policy's geometry encoder is the given VGGT, and it stayed frozen through training
    for k, v in policy.vggt.aggregator.state_dict().items():
        assert torch.equal(v, ref[k]), f"VGGT tensor {k} differs from the checkpoint"
    loaded = VLAPolicy.from_pretrained(str(tmp_path / "ck"))
    batch = collate([val_ds[0], val_ds[1]])
    obs = {k: batch[k] for k in ("images", "instruction", "state")}
    noise = torch.randn(2, policy.config.expert.horizon, policy.config.expert.action_dim)
    policy.eval()
    with torch.no_grad():
        a = policy.sample_actions(obs, noise=noise)
        b = loaded.sample_actions(obs, noise=noise)
    assert torch.allclose(a, b, atol=1e-5)


def test_several_data_folders_train_as_one_dataset(bags, tmp_path):
    from mix3d_core.data.synthetic import write_episode
    from mix3d_core.policy import PolicyConfig
    from mix3d_core.train.config import load_config
    from mix3d_core.train.run import build_datasets

    more = tmp_path / "more"
    for i in (5, 6):
        write_episode(more, f"ep{i}", steps=8, hw=(32, 32), seed=i)
    pcfg = PolicyConfig.tiny()
    cfg = load_config("tiny", overrides={"data": [str(bags), str(more)], "val_fraction": 0.0})
    train, _ = build_datasets(cfg, pcfg)
    assert len(train.episodes) == 7  # five from the first collection, two from the second
    # a missing folder among several is named, and nothing is trained on the rest silently
    cfg = load_config("tiny", overrides={"data": [str(bags), str(tmp_path / "nope")]})
    with pytest.raises(FileNotFoundError, match="nope"):
        build_datasets(cfg, pcfg)


def test_training_stops_its_data_workers_before_it_returns(bags, tmp_path):
    """No DataLoader worker process outlives `mix3d train` run in-process. Automatic garbage
    collection is off while it runs, so only what training itself shuts down can end them (left to
    a later full collection, their shutdown stalled that collection for about 11 s)."""
    import gc
    import multiprocessing as mp

    gc.collect()
    before = set(mp.active_children())
    gc.disable()
    try:
        _train(bags, tmp_path / "w", 3, "--set", "num_workers=2")
        left = [p for p in mp.active_children() if p not in before]
    finally:
        gc.enable()
    assert not left, f"data workers still running after training returned: {left}"
