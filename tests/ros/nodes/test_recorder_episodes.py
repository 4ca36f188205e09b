"""Episode splitting of the recorder without a ROS graph: bags, kept latched topics, bad events."""
from __future__ import annotations

import numpy as np
import pytest

from mix3d_core import contract
from mix3d_core.data.bag_reader import BagReader
from mix3d_core.contract import EPISODE_EVENT, mix3d_typestore
from mix3d_ros.nodes.episode_recorder import EpisodeRecorder, ReorderBuffer

TS = mix3d_typestore()


def _cdr(msg, msgtype) -> bytes:
    return bytes(TS.serialize_cdr(msg, msgtype))


def _event(kind, eid, t, instruction="stack", **kw) -> bytes:
    return _cdr(contract.episode_event_msg(kind, t, episode_id=eid, task="stack_task", instruction=instruction,
                                    seed=7, **kw), EPISODE_EVENT)


def _joint(t) -> bytes:
    return _cdr(contract.joint_state_msg(["a", "b"], [t * 1e-9, 1.0], [0.0, 0.0], t), contract.JOINT_STATE)


def _feed(rec, topic, msgtype, data, t):
    rec.on_message(topic, msgtype, data, t)


def test_split_keep_latched_and_drop_outside(tmp_path):
    rec = EpisodeRecorder(tmp_path, preroll_s=0.0)
    info = _cdr(contract.camera_info_msg(np.eye(3), 4, 3, 5), contract.CAMERA_INFO)
    _feed(rec, contract.INSTRUCTION_TOPIC, contract.STRING, _cdr(contract.string_msg("stack"), contract.STRING), 1)
    _feed(rec, "/camera/primary/camera_info", contract.CAMERA_INFO, info, 2)
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(3), 3)           # outside: dropped
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "a/b", 10), 10)
    for t in (11, 12, 13):
        _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(t), t)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_END, "a/b", 14, success=True, steps=3), 14)
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(15), 15)         # outside again
    # second episode with a new instruction: the kept (old) one is stale and not written
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "a/b", 20, instruction="new"), 20)
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(21), 21)
    rec.close()                                                              # no END: still closed
    assert [p.name for p in rec.bags] == ["a_b", "a_b_1"]
    assert rec.dropped_outside == {contract.JOINT_STATES_TOPIC: 2}
    with BagReader(rec.bags[0]) as r:
        assert r.complete
        msgs = list(r.messages())
        assert [m.topic for m in msgs[:3]] == [contract.EPISODE_TOPIC, "/camera/primary/camera_info",
                                               contract.INSTRUCTION_TOPIC]
        assert all(m.log_time == 10 for m in msgs[:3]) and msgs[1].data == info
        assert r.topics[contract.JOINT_STATES_TOPIC][1] == 3
        ep = r.episode()
        assert (ep.task, ep.seed, ep.success, ep.steps) == ("stack_task", 7, True, 3)
        assert r.custom_data["mix3d.success"] == "true" and r.custom_data["mix3d.seed"] == "7"
    with BagReader(rec.bags[1]) as r:
        assert contract.INSTRUCTION_TOPIC not in r.topics
        assert r.topics["/camera/primary/camera_info"][1] == 1
        assert r.episode().success is None and "mix3d.success" not in r.custom_data


def test_preroll_takes_the_reset_observation_not_chunks(tmp_path):
    rec = EpisodeRecorder(tmp_path, preroll_s=0.5)
    s = 1_000_000_000
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(1 * s), 1 * s)            # too old
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(9 * s), 9 * s)            # older than 0.5 s
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(98 * s // 10), 98 * s // 10)  # reset obs
    chunk = _cdr(contract.action_chunk_msg(np.zeros((2, 7)), 99 * s // 10), contract.TRAJECTORY)
    _feed(rec, contract.ACTION_TOPIC, contract.TRAJECTORY, chunk, 99 * s // 10)                    # previous episode's
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "p", 10 * s), 10 * s)
    rec.close()
    with BagReader(rec.bags[0]) as r:
        msgs = list(r.messages())
    assert [(m.topic, m.log_time) for m in msgs] == [(contract.JOINT_STATES_TOPIC, 98 * s // 10), (contract.EPISODE_TOPIC, 10 * s)]
    assert msgs[0].data == _joint(98 * s // 10)
    assert rec.dropped_outside == {contract.JOINT_STATES_TOPIC: 2, contract.ACTION_TOPIC: 1}


def test_duplicate_and_bad_events(tmp_path, caplog):
    rec = EpisodeRecorder(tmp_path)
    start = _event(contract.EVENT_START, "", 10)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_END, "x", 5), 5)   # END first: ignored
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, start, 10)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, start, 11)          # durable re-delivery: ignored
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, b"\x00\x01\x00\x00garbage", 12)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "", 13), 13)  # closes the open one
    rec.close()
    assert [p.name for p in rec.bags] == ["episode_0000", "episode_0001"]
    assert "without an open episode" in caplog.text and "unparsable" in caplog.text
    with BagReader(rec.bags[0]) as r:
        assert r.topics[contract.EPISODE_TOPIC][1] == 1


def test_no_split_records_everything(tmp_path):
    rec = EpisodeRecorder(tmp_path, split=False)
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(1), 1)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_END, "x", 2), 2)
    rec.close()
    (bag,) = rec.bags
    with BagReader(bag) as r:
        assert {t: n for t, (_, n) in r.topics.items()} == {contract.JOINT_STATES_TOPIC: 1, contract.EPISODE_TOPIC: 1}


def test_reorder_buffer_releases_in_receive_order():
    buf = ReorderBuffer()
    for t, topic in [(5, "b"), (3, "a"), (5, "c"), (9, "d")]:
        buf.push(t, topic, "T", b"")
    assert [m[0] for m in buf.pop_until(5)] == ["a", "b", "c"]     # ties keep push order
    assert len(buf) == 1 and [m[3] for m in buf.pop_until()] == [9]


def test_bad_episode_dir(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OSError):
        EpisodeRecorder(tmp_path / "f")


def test_a_republished_observation_is_written_once(tmp_path):
    """A lockstep sim re-sends the observation it waits on: byte-identical repeats are not
    written again (counted), a new message with the same payload but a new stamp is."""
    rec = EpisodeRecorder(tmp_path, preroll_s=0.0)
    s = 1_000_000_000
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "r", 1 * s), 1 * s)
    for t_recv in (2 * s, 3 * s, 4 * s):  # the observation stamped 2 s, received three times
        _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(2 * s), t_recv)
    _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(5 * s), 5 * s)
    _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_END, "r", 6 * s), 6 * s)
    rec.close()
    with BagReader(rec.bags[0]) as r:
        assert r.topics[contract.JOINT_STATES_TOPIC][1] == 2
    assert rec.repeats == {contract.JOINT_STATES_TOPIC: 2}


def test_every_bag_carries_the_recorded_embodiment(tmp_path):
    from mix3d_core.contract import WIDOWX, WIDOWX_JOINT

    for spec, out in ((WIDOWX_JOINT, tmp_path / "joint"), (None, tmp_path / "default")):
        rec = EpisodeRecorder(out, preroll_s=0.0, **({"embodiment": spec} if spec else {}))
        _feed(rec, contract.EPISODE_TOPIC, EPISODE_EVENT, _event(contract.EVENT_START, "e", 10), 10)
        _feed(rec, contract.JOINT_STATES_TOPIC, contract.JOINT_STATE, _joint(11), 11)
        rec.close()
        with BagReader(rec.bags[0]) as r:
            assert r.embodiment == (spec or WIDOWX)
