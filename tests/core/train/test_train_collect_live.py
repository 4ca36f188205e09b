"""`mix3d collect --live` (sim_node + expert + recorder on loopback DDS) vs in-process collection."""
from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from mix3d_core.cli.main import main as mix3d
from mix3d_core import contract

pytest.importorskip("sim_bridge.ros.sim_node")
pytest.importorskip("mix3d_ros.nodes.recorder_node")

pytestmark = [pytest.mark.ros, pytest.mark.slow]
ARGS = ["--tasks", "carrot_on_plate", "--episodes", "2", "--seed", "3", "--image-size", "32",
        "--max-steps", "5"]


def _topics(bag):
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return ({t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]},
            meta["custom_data"])


def test_live_and_in_process_record_the_same_episodes(tmp_path):
    from mix3d_core.data import BagDataset, DatasetConfig

    live, inproc = tmp_path / "live", tmp_path / "inproc"
    assert mix3d(["collect", "--live", "--out", str(live), *ARGS]) == 0
    assert mix3d(["collect", "--out", str(inproc), *ARGS]) == 0
    for eid in ("carrot_on_plate_s00003", "carrot_on_plate_s00004"):
        (lc, lmeta), (ic, imeta) = _topics(live / eid), _topics(inproc / eid)
        # the live robot side (sim_node) also records what it executed; in-process collection
        # records its one-step chunks only (they are the executed actions)
        assert set(lc) - {contract.EXECUTED_ACTION_TOPIC} == set(ic), f"{eid}: topics differ"
        assert lc[contract.EXECUTED_ACTION_TOPIC] == int(lmeta["mix3d.steps"]), f"{eid}: one executed action per step"
        for topic in ("/camera/primary/image_raw", "/camera/wrist/image_raw", "/joint_states",
                      "/mix3d/action_chunk", "/clock", "/mix3d/episode"):
            assert lc[topic] == ic[topic], f"{eid}: {topic} has {lc[topic]} live vs {ic[topic]} in-process"
        for key in ("mix3d.task", "mix3d.seed", "mix3d.steps", "mix3d.success"):
            assert lmeta[key] == imeta[key], key
    assert json.loads((live / "collect_summary.json").read_text())["mode"] == "live"
    assert sorted(p.name for p in live.iterdir() if p.is_dir()) == ["carrot_on_plate_s00003",
                                                                     "carrot_on_plate_s00004"]
    cfg = DatasetConfig(image_size=(32, 32), chunk_len=2)
    a, b = BagDataset(live, cfg), BagDataset(inproc, cfg)
    assert len(a) == len(b) == 10
    for ea, eb in zip(a.episodes, b.episodes):  # same seed, same expert: same demonstrations
        np.testing.assert_allclose(ea.actions, eb.actions, atol=1e-9)
        np.testing.assert_allclose(ea.state, eb.state, atol=1e-9)
