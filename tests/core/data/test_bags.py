"""Bag writing and reading: rosbags AnyReader and mcap_ros2 agree; killed writers; bad paths."""
from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader

from mix3d_core.data import BagError, BagReader, BagWriterConfig
from mix3d_core import contract
from mix3d_core.data import synthetic
from mix3d_core.contract import BUNDLED_MSGS, MIX3D_MSGS, mix3d_typestore

REPO = Path(__file__).resolve().parents[3]


def test_bundled_msgs_match_msg_package():
    assert tuple(BUNDLED_MSGS) == MIX3D_MSGS  # registered in this (dependency) order
    for typename, text in BUNDLED_MSGS.items():
        name = typename.rsplit("/", 1)[1]
        assert text == (REPO / f"ros2_ws/src/mix3d_msgs/msg/{name}.msg").read_text(), typename


def test_anyreader_and_mcap_ros2_agree(tmp_path):
    bag = synthetic.write_episode(tmp_path, "ep0", steps=5, hw=(24, 32), seed=7)
    assert (bag / "metadata.yaml").is_file()
    with AnyReader([bag], default_typestore=mix3d_typestore()) as r:
        counts = {t: i.msgcount for t, i in r.topics.items()}
        imgs_a = [(c.topic, bytes(r.deserialize(d, c.msgtype).data))
                  for c, _, d in r.messages() if c.msgtype == contract.IMAGE]
    mcap_file = next(bag.glob("*.mcap"))
    counts_b: dict[str, int] = {}
    imgs_b = []
    for m in read_ros2_messages(str(mcap_file)):
        counts_b[m.channel.topic] = counts_b.get(m.channel.topic, 0) + 1
        if m.schema.name == contract.IMAGE:
            imgs_b.append((m.channel.topic, bytes(m.ros_msg.data)))
    assert counts == counts_b
    assert counts[contract.image_topic("primary")] == 5 and counts[contract.ACTION_TOPIC] == 5
    assert counts[contract.EPISODE_TOPIC] == 2 and counts[contract.JOINT_STATES_TOPIC] == 5
    assert sorted(imgs_a) == sorted(imgs_b)
    expected = synthetic.frame(3, 1, (24, 32)).tobytes()
    assert (contract.image_topic("wrist"), expected) in imgs_a
    with BagReader(bag) as r:
        assert r.complete
        ep = r.episode()
        assert (ep.episode_id, ep.task, ep.seed, ep.success, ep.steps) == ("ep0", "pick_cube", 7, True, 5)
        assert r.custom_data["mix3d.success"] == "true"
        acts = [contract.action_chunk_to_array(r.decode(m))[0] for m in r.messages([contract.ACTION_TOPIC])]
        np.testing.assert_allclose(acts, [synthetic.action(s) for s in range(5)])


def test_truncated_copy_reads_up_to_last_chunk(tmp_path, caplog):
    cfg = BagWriterConfig(chunk_size=4096, flush_interval_s=10.0)
    bag = synthetic.write_episode(tmp_path / "src", "ep", steps=10, hw=(32, 32), cfg=cfg)
    data = next(bag.glob("*.mcap")).read_bytes()
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "ep_0.mcap").write_bytes(data[: len(data) // 2])
    with caplog.at_level(logging.WARNING):
        with BagReader(cut) as r:
            assert not r.complete
            n = r.topics[contract.image_topic("primary")][1]
            assert 1 <= n < 10
            first = next(r.messages([contract.image_topic("primary")]))
            assert bytes(r.decode(first).data) == synthetic.frame(0, 0, (32, 32)).tobytes()
    assert "incomplete bag" in caplog.text


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from mix3d_core.data import BagWriterConfig, EpisodeBagWriter, synthetic
    cfg = BagWriterConfig(chunk_size=1 << 30, flush_interval_s=0.05)
    w = EpisodeBagWriter(sys.argv[1], "ep", cfg)
    w.start_episode(0, task="t", instruction="i", seed=1)
    for s in range(10_000):
        t = w.write_observation(synthetic.observation(s, hw=(16, 16)))
        w.write_action_chunk(synthetic.action(s), t)
        print(s, flush=True)
        time.sleep(0.01)
""")


def test_sigkill_writer_midepisode(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(tmp_path)],
                            stdout=subprocess.PIPE, text=True, env=os.environ | {"OMP_NUM_THREADS": "1"})
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= 40:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    last = max([last] + [int(x) for x in proc.stdout.read().split()])
    bag = tmp_path / "ep"
    assert not (bag / "metadata.yaml").exists()
    with BagReader(bag) as r:
        n = r.topics[contract.ACTION_TOPIC][1]
        # chunks are flushed every 50 ms (~5 steps of 10 ms): only the chunk in progress is lost
        assert 30 <= n <= last + 1 and last + 1 - n <= 10, (n, last)
        assert r.episode().task == "t" and r.episode().success is None


def test_bad_paths_name_the_file(tmp_path):
    with pytest.raises(BagError, match="nothing_here"):
        BagReader(tmp_path / "nothing_here")
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(BagError, match="empty_dir"):
        BagReader(empty)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(BagError, match="junk_0.mcap"):
        BagReader(junk)


def test_metadata_parses_the_same_under_libyaml_and_pure_python(tmp_path):
    """bag_files and read_custom_data parse metadata.yaml with libyaml where PyYAML has it; a
    recorded bag's metadata (QoS profiles, custom_data, file list) comes out as the pure-Python
    safe loader reads it, and a malformed one is still a BagError naming the file."""
    import yaml

    from mix3d_core.data.bag_reader import bag_files, load_metadata, read_custom_data

    bag = synthetic.write_episode(tmp_path, "ep0", steps=3, seed=11)
    meta = bag / "metadata.yaml"
    assert load_metadata(meta) == yaml.safe_load(meta.read_text())
    assert read_custom_data(bag)["mix3d.seed"] == "11"
    assert bag_files(bag) == (bag, [bag / p for p in yaml.safe_load(meta.read_text())
                                    ["rosbag2_bagfile_information"]["relative_file_paths"]])
    meta.write_text("rosbag2_bagfile_information: {relative_file_paths: [unclosed\n")
    with pytest.raises(BagError, match="metadata.yaml: malformed"):
        bag_files(bag)
