"""`mix3d pretrain-mllm`: the grounding stand-in for a pretrained MLLM learns where objects are, and
its output directory plugs into policy training as the policy's MLLM."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mix3d_core.cli.main import main as mix3d
from mix3d_core.models.mllm import MLLMConfig
from mix3d_core.pretrain.grounding import GroundingPretrainConfig, render_scenes, render_scenes_parallel
from mix3d_core.train.config import ConfigError, load_config
from mix3d_core.train.run import build_policy

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def grounded(tmp_path_factory):
    out = tmp_path_factory.mktemp("grounded")
    torch.manual_seed(0)
    assert mix3d(["pretrain-mllm", "--out", str(out), "--scenes", "192", "--heldout", "48", "--steps", "150",
                  "--batch-size", "16", "--image-size", "112", "--threads", "2", "--quiet"]) == 0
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

    cfg = load_config("tiny", overrides={"policy.fusion": "none", "policy.mllm.model_dir": str(grounded)})
    policy = build_policy(cfg)
    saved = MLLMEncoder.from_pretrained(grounded)
    for (name, a), (_, b) in zip(policy.mllm.model.state_dict().items(), saved.model.state_dict().items()):
        assert torch.equal(a, b), name
    with pytest.raises(ConfigError, match="policy.mllm.no_such_field"):
        load_config("tiny", overrides={"policy.fusion": "none", "policy.mllm.no_such_field": 1})


def test_rendering_in_several_processes_gives_the_same_scenes():
    cfg = GroundingPretrainConfig(snapshots_per_episode=2, snapshot_every=2, image_size=32)
    # 20 scenes = 2.5 rounds of the four tasks: the chunks split at a round, the last one is short
    one = render_scenes(cfg, 20, seed_base=77, progress=False)
    two = render_scenes_parallel(cfg, 20, seed_base=77, workers=2, progress=False)
    for key in ("images", "task_ids", "labels"):
        np.testing.assert_array_equal(one[key], two[key], err_msg=key)


def test_mllm_view_size_gives_a_finer_token_grid_that_the_policy_keeps(tmp_path):
    from mix3d_core.models.mllm import MLLMEncoder
    from mix3d_core.policy.model import VLAPolicy

    out = tmp_path / "g224"
    assert mix3d(["pretrain-mllm", "--out", str(out), "--scenes", "8", "--heldout", "4", "--steps", "2",
                  "--batch-size", "4", "--threads", "2", "--quiet", "--mllm-view-size", "224"]) == 0
    assert json.loads((out / "pretrain_config.json").read_text())["mllm_view_size"] == 224
    imgs = torch.rand(1, 2, 3, 112, 112)                                      # [B, V, 3, h, w]
    default = MLLMEncoder.from_config(MLLMConfig.tiny())
    n_default = int(default.encode(imgs, ["pick"]).mask.sum())
    policy = build_policy(load_config("tiny", overrides={"policy.fusion": "none", "policy.mllm.model_dir": str(out)}))
    # two views: 7x7 instead of 4x4 merged tokens each
    assert int(policy.mllm.encode(imgs, ["pick"]).mask.sum()) - n_default == 2 * (49 - 16)
    policy.save_pretrained(str(tmp_path / "ckpt"))  # the checkpoint's own MLLM copy resizes the same way
    again = VLAPolicy.from_pretrained(str(tmp_path / "ckpt"))
    assert int(again.mllm.encode(imgs, ["pick"]).mask.sum()) - n_default == 2 * (49 - 16)


def test_bad_arguments_are_clear_errors(tmp_path, capsys):
    assert mix3d(["pretrain-mllm", "--out", str(tmp_path / "o"), "--steps", "0"]) == 2
    assert "steps must be >= 1" in capsys.readouterr().err
    assert mix3d(["pretrain-mllm", "--out", str(tmp_path / "o"), "--mllm-view-size", "100"]) == 2
    assert "multiple of 32" in capsys.readouterr().err
    assert mix3d(["pretrain-mllm", "--out", str(tmp_path / "o"), "--workers", "0"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing was written for a rejected command
