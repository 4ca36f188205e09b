"""`mix3d pretrain-mllm`: the grounding stand-in for a pretrained MLLM learns where objects are, and
its output directory plugs into policy training as the policy's MLLM."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mix3d_core.cli.main import main as mix3d
from mix3d_core.train.config import ConfigError, TrainConfig
from mix3d_core.train.grounding_pretrain import GroundingPretrainConfig, render_scenes
from mix3d_core.train.run import build_policy

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def grounded(tmp_path_factory):
    out = tmp_path_factory.mktemp("grounded")
    torch.manual_seed(0)
    assert mix3d(["pretrain-mllm", "--out", str(out), "--scenes", "192", "--heldout", "48", "--steps", "150",
                  "--batch-size", "16", "--threads", "2", "--quiet"]) == 0
    return out


def test_scenes_are_labelled_with_the_privileged_object_positions():
    cfg = GroundingPretrainConfig(scenes=4, heldout=1, snapshots_per_episode=2, snapshot_every=2, image_size=56)
    data = render_scenes(cfg, 4, seed_base=123, progress=False)
    assert data["images"].shape == (4, 2, 56, 56, 3) and data["images"].dtype == np.uint8
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    env = SimEnv(SimConfig(render_depth=False))
    env.reset(sorted(TASKS)[0], 123)  # the first snapshot's scene, before the arm can move objects
    task = env.task
    want = np.concatenate([env.object_position(task.source)[:2], env.object_position(task.target)[:2]])
    env.close()
    np.testing.assert_allclose(data["labels"][0], want, atol=5e-3)
    assert data["labels"][2, 0] != data["labels"][0, 0]  # the next episode has another layout


def test_grounding_learns_object_positions(grounded):
    m = json.loads((grounded / "metrics.json").read_text())
    assert m["train"]["loss_last20"] < 0.6 * m["train"]["loss_first20"], m["train"]
    after, before = m["heldout"]["after"], m["heldout"]["before"]
    # held-out scenes (other seeds): better than the untrained model and than always guessing the mean
    assert after["model"]["source_cm"] < before["model"]["source_cm"]
    assert after["model"]["source_cm"] < after["train_mean"]["source_cm"], after


def test_grounded_mllm_becomes_the_policys_mllm(grounded):
    from mix3d_core.models.mllm import MLLMEncoder

    cfg = TrainConfig(preset="tiny", fusion="none", policy={"mllm.model_dir": str(grounded)})
    policy = build_policy(cfg)
    saved = MLLMEncoder.from_pretrained(grounded)
    for (name, a), (_, b) in zip(policy.mllm.model.state_dict().items(), saved.model.state_dict().items()):
        assert torch.equal(a, b), name
    with pytest.raises(ConfigError, match="mllm.<field>"):
        build_policy(TrainConfig(preset="tiny", fusion="none", policy={"mllm.no_such_field": 1}))


def test_bad_arguments_are_clear_errors(tmp_path, capsys):
    assert mix3d(["pretrain-mllm", "--out", str(tmp_path / "o"), "--steps", "0"]) == 2
    assert "steps must be >= 1" in capsys.readouterr().err
    afile = tmp_path / "file"
    afile.write_text("x")
    assert mix3d(["pretrain-mllm", "--out", str(afile)]) == 2
    assert "not a directory" in capsys.readouterr().err
    assert mix3d(["pretrain-mllm", "--out", str(tmp_path / "o"), "--threads", "0"]) == 2
    assert not (tmp_path / "o").exists()  # nothing was written for a rejected command
