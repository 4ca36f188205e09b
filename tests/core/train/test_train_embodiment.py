"""Training reads the robot from its data: bags of the SO-101-like arm (6 joints, 6-D joint-position
actions) train a policy for it; bags of two robots, or a warm start from a checkpoint of another
robot, are refused before anything is built, in one line naming both."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from embodiment_kit import SO101_LIKE

from mix3d_core.cli.main import main as mix3d
from mix3d_core.contract import WIDOWX
from mix3d_core.data.synthetic import write_episode

pytestmark = pytest.mark.slow
SHIPPED = Path(__file__).resolve().parents[3] / "checkpoints" / "mix3d_tiny_gated"

COMMON = ["--preset", "tiny", "--set", "batch_size=2", "--set", "num_workers=0", "--set", "warmup_steps=1",
          "--set", "val_every=1000", "--set", "val_batches=1", "--set", "save_every=1000",
          "--set", "policy.camera_names=[front,wrist]", "--set", "policy.image_size=56"]


@pytest.fixture(scope="module")
def so_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("so101")
    for i in range(3):
        write_episode(root, f"so{i}", steps=5, hw=(32, 32), seed=i, embodiment=SO101_LIKE)
    return root


@pytest.fixture(scope="module")
def so_ckpt(so_bags, tmp_path_factory):
    """A 2-step run on the SO-101-like bags (a tiny policy for that arm, random but for two steps)."""
    out = tmp_path_factory.mktemp("so_run") / "ckpt"
    torch.set_num_threads(1)
    assert mix3d(["train", "--data", str(so_bags), "--out", str(out), "--max-steps", "2", *COMMON]) == 0
    return out


def _stderr_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    return err[-1] if err else ""


def test_training_on_so101_bags_builds_an_so101_policy(so_ckpt, tmp_path, one_thread, capsys):
    from mix3d_core.policy import VLAPolicy
    from mix3d_core.policy.checkpoint import embodiment_of_checkpoint

    out = so_ckpt
    assert embodiment_of_checkpoint(out) == SO101_LIKE
    saved = json.loads((out / "config.json").read_text())
    assert saved["embodiment"]["name"] == "so101_like" and saved["action_names"] == list(SO101_LIKE.action_names)
    policy = VLAPolicy.from_pretrained(str(out))
    cfg = policy.config
    assert (cfg.expert.action_dim, cfg.expert.state_dim, cfg.control_dt) == (6, 6, pytest.approx(1 / 30))
    obs = {"images": torch.rand(1, 2, 3, 56, 56), "state": torch.zeros(1, 6), "instruction": ["pick"]}
    with torch.no_grad():
        assert policy.sample_actions(obs).shape == (1, cfg.expert.horizon, 6)
    # the WidowX sim is not the robot it was trained for: `mix3d eval` refuses it in one line
    pytest.importorskip("sim_bridge.env")
    capsys.readouterr()
    rc = mix3d(["eval", "--ckpt", str(out), "--tasks", "carrot_on_plate", "--episodes", "1", "--out", str(tmp_path / "ev")])
    line = _stderr_line(capsys)
    assert rc == 2 and f"mix3d eval of {out} in 'mujoco': embodiment 'so101_like'" in line
    assert "does not match 'widowx_250s_sim'" in line and not (tmp_path / "ev" / "eval.json").exists()


def test_bags_of_two_robots_are_refused_in_one_line(so_bags, tmp_path, capsys):
    wx = tmp_path / "wx"
    write_episode(wx, "wx0", steps=5, hw=(32, 32), cameras=("front", "wrist"))
    rc = mix3d(["train", "--data", str(so_bags), str(wx), "--out", str(tmp_path / "o"), "--max-steps", "1", *COMMON])
    line = _stderr_line(capsys)
    assert rc == 2 and "mix two robots" in line and "'so101_like'" in line and "'widowx_250s_sim'" in line
    assert "state 6 [shoulder_pan" in line and not (tmp_path / "o").exists()


def test_resuming_on_another_robots_bags_is_refused_in_one_line(so_ckpt, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(so_ckpt, run)
    wx = tmp_path / "wx"
    for i in range(2):
        write_episode(wx, f"wx{i}", steps=5, hw=(32, 32), cameras=("front", "wrist"), seed=i)
    capsys.readouterr()
    rc = mix3d(["train", "--data", str(wx), "--out", str(run), "--max-steps", "4", "--resume", *COMMON])
    line = _stderr_line(capsys)
    assert rc == 2 and line.startswith(f"mix3d train: cannot resume {run} on {wx}: embodiment 'so101_like'")
    assert "'widowx_250s_sim'" in line


def test_warm_start_from_another_robot_is_refused_in_one_line(so_bags, tmp_path, capsys):
    # the shipped WidowX checkpoint: only its config.json is read before the refusal
    rc = mix3d(["train", "--data", str(so_bags), "--out", str(tmp_path / "o"), "--max-steps", "1",
                "--init-from", str(SHIPPED), *COMMON])
    line = _stderr_line(capsys)
    assert rc == 2 and line.count("embodiment") == 1 and f"--init-from {SHIPPED} on" in line
    assert f"embodiment {WIDOWX.describe()} does not match {SO101_LIKE.describe()}" in line


def test_a_saved_train_config_keeps_the_robot(tmp_path):
    import dataclasses

    from mix3d_core.train.config import load_config, save_config

    cfg = load_config("tiny")
    so = dataclasses.replace(cfg, policy=cfg.policy.for_embodiment(SO101_LIKE))
    save_config(so, tmp_path / "train_config.yaml")
    assert load_config("tiny", files=[tmp_path / "train_config.yaml"]) == so
