"""Live collection survives a lost reset observation (joint states are best effort)."""
from __future__ import annotations

import logging

import pytest
import yaml

pytest.importorskip("sim_bridge.ros.sim_node")
pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_lost_reset_observation_is_answered_directly(tmp_path, monkeypatch, caplog):
    from mix3d_core import contract
    from mix3d_ros.graph import collect_live as live

    dropped = []
    answer_state = live.ExpertNode._on_state

    def lossy(self, msg):
        if self._armed and not dropped:  # the first observation of the episode never arrives
            dropped.append(msg.header.stamp)
            return
        answer_state(self, msg)

    monkeypatch.setattr(live.ExpertNode, "_on_state", lossy)
    with caplog.at_level(logging.WARNING, logger=live.__name__):
        records = live.collect_live(["carrot_on_plate"], 1, tmp_path, seed=7, image_size=32, max_steps=4)
    assert dropped, "the test did not drop the reset observation"
    assert any("answering it directly" in r.getMessage() for r in caplog.records)
    assert len(records) == 1
    meta = yaml.safe_load((tmp_path / records[0].episode_id / "metadata.yaml").read_text())
    info = meta["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    steps = int(info["custom_data"]["mix3d.steps"])
    assert steps == 4
    assert counts[contract.EXECUTED_ACTION_TOPIC] == steps  # every step ran on a chunk, none held
