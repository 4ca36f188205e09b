"""Policy-in-the-loop demos in the real sim: the bag keeps the expert's actions as labels while
the env runs the policy's on the steps it drove, and `mix3d collect --driver-policy` records them
from a saved checkpoint."""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from mix3d_core.cli.main import EXIT_BAD_INPUT, main
from mix3d_core.train.collect import EpisodePlan, make_env, record_episode
from mix3d_core.train.perturb import PerturbConfig
from mix3d_core.train.policy_driver import DriverConfig, PolicyDriver
from recording_kit import RecordingEnv, bag_labels  # tests/sim_bridge helper


class _Sideways:
    """A policy that drifts 1 cm along +y per step with the gripper open: an error with a direction."""

    horizon, execute_steps = 4, None

    def reset(self, task, instruction, seed) -> None:
        pass

    def plan(self, obs) -> np.ndarray:
        return np.tile(np.array([0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 1.0]), (self.horizon, 1))  # [T, 7]


def _custom(bag) -> dict:
    return yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["custom_data"]


def test_bag_keeps_the_experts_labels_while_the_env_runs_the_policys_steps(tmp_path):
    env = make_env(image_size=32)
    try:
        rec_env = RecordingEnv(env)
        driver = PolicyDriver(_Sideways(), DriverConfig(prob=0.5), name="sideways")
        rec = record_episode(rec_env, EpisodePlan("ep", "carrot_on_plate", 3), tmp_path, driver=driver)
        with pytest.raises(ValueError, match="exclusive"):
            record_episode(env, EpisodePlan("both", "carrot_on_plate", 3), tmp_path, driver=driver,
                           perturb=PerturbConfig(prob=0.3))
    finally:
        env.close()
    got, ran = bag_labels(tmp_path / "ep"), np.array(rec_env.executed)
    assert got.shape == ran.shape
    drove = np.all(np.isclose(ran, _Sideways().plan(None)[0]), axis=1)
    differs = np.any(np.abs(got - ran) > 1e-9, axis=1)
    custom = _custom(tmp_path / "ep")
    assert int(custom["mix3d.driver_steps"]) == int(drove.sum()) == int(differs.sum()) > 0
    assert (custom["mix3d.driver_policy"], custom["mix3d.driver_prob"]) == ("sideways", "0.5")
    assert custom["mix3d.altered_steps"] == ",".join(map(str, np.flatnonzero(drove)))
    # the expert steers back: the steps right after the policy drove are labelled with a move
    # against its +y drift more often than with one along it
    after = got[1:][drove[:-1]]
    assert np.mean(after[:, 1] < 0) > 0.5
    assert rec.steps == len(ran)
    assert not (tmp_path / "both").exists()  # refused before anything was written


def test_cli_collects_with_a_saved_policy_and_refuses_bad_settings(tmp_path, capsys):
    import torch

    from mix3d_core.policy import PolicyConfig, VLAPolicy

    torch.manual_seed(0)
    ckpt = tmp_path / "tiny"
    VLAPolicy(PolicyConfig.tiny(fusion="none", expert_kw={"horizon": 4})).save_pretrained(str(ckpt))
    base = ["collect", "--tasks", "stack_blocks", "--episodes", "1", "--image-size", "32", "--max-steps", "12",
            "--seed", "9", "--driver-policy", str(ckpt)]
    assert main(base + ["--out", str(tmp_path / "ok"), "--driver-prob", "1"]) == 0
    custom = _custom(tmp_path / "ok" / "stack_blocks_s00009")
    assert custom["mix3d.driver_policy"] == "tiny" and int(custom["mix3d.driver_steps"]) > 0
    capsys.readouterr()
    assert main(base + ["--out", str(tmp_path / "p0"), "--driver-prob", "0"]) == EXIT_BAD_INPUT
    assert "driver probability" in capsys.readouterr().err
    assert main(base[:-1] + [str(tmp_path / "missing"), "--out", str(tmp_path / "m")]) == EXIT_BAD_INPUT
    assert "missing" in capsys.readouterr().err
    assert main(base + ["--out", str(tmp_path / "k"), "--perturb-prob", "0.3"]) == EXIT_BAD_INPUT
    assert "exclusive" in capsys.readouterr().err
    assert not (tmp_path / "k").exists()  # refused before the output folder was made
    assert main(base + ["--out", str(tmp_path / "l"), "--live"]) == EXIT_BAD_INPUT
    assert "in-process only" in capsys.readouterr().err
