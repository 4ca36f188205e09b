"""`mix3d collect` in-process: expert episodes as bags, seeds recorded, failures kept and marked."""
from __future__ import annotations

import json

import pytest
import yaml

from mix3d_core.cli.main import main as mix3d

pytest.importorskip("sim_bridge.env")


def _custom(bag):
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return meta["custom_data"], {t["topic_metadata"]["name"]: t["message_count"]
                                 for t in meta["topics_with_message_count"]}


def test_collect_in_process_writes_readable_bags(tmp_path):
    from mix3d_core.data import BagDataset, DatasetConfig

    out = tmp_path / "demos"
    # a 4-step limit is too short for the expert: those episodes must be kept, marked failed
    assert mix3d(["collect", "--tasks", "carrot_on_plate,stack_blocks", "--episodes", "2", "--out",
                  str(out), "--seed", "7", "--image-size", "32", "--max-steps", "4"]) == 0
    summary = json.loads((out / "collect_summary.json").read_text())
    assert summary["episodes"] == 4 and summary["successes"] == 0
    assert sorted((r["task"], r["seed"]) for r in summary["records"]) == [
        ("carrot_on_plate", 7), ("carrot_on_plate", 8), ("stack_blocks", 7), ("stack_blocks", 8)]
    for rec in summary["records"]:
        custom, counts = _custom(out / rec["episode_id"])
        assert custom["mix3d.seed"] == str(rec["seed"]) and custom["mix3d.task"] == rec["task"]
        assert custom["mix3d.success"] == "false" and custom["mix3d.steps"] == "4"
        # 4 actions; 5 observations (the last one, after the final action, shows the outcome)
        assert counts["/mix3d/action_chunk"] == 4 and counts["/joint_states"] == 5
        assert counts["/camera/primary/image_raw"] == counts["/camera/wrist/image_raw"] == 5
        assert counts["/mix3d/episode"] == 2 and counts["/clock"] == 5
    ds = BagDataset(out, DatasetConfig(image_size=(32, 32), chunk_len=3))
    assert len(ds) == 16 and not ds.skipped
    # every bag says which robot recorded it: the sim's WidowX, at the collected resolution
    from mix3d_core.contract import WIDOWX

    assert {e.embodiment for e in ds.episodes} == {WIDOWX.with_cameras(WIDOWX.camera_names,
                                                                       {"primary": (32, 32), "wrist": (32, 32)})}
    assert {e.instruction for e in ds.episodes} == {"put carrot on plate",
                                                    "stack the green block on the yellow block"}
    assert ds[0]["images"].shape == (2, 3, 32, 32)
    # re-collecting into the same folder would overwrite episodes: refused, naming them
    assert mix3d(["collect", "--tasks", "carrot_on_plate", "--episodes", "1", "--out", str(out),
                  "--seed", "7", "--image-size", "32"]) == 2


def test_collect_rejects_unknown_task(tmp_path, capsys):
    assert mix3d(["collect", "--tasks", "fly_to_moon", "--episodes", "1", "--out", str(tmp_path)]) == 2
    assert "fly_to_moon" in capsys.readouterr().err
