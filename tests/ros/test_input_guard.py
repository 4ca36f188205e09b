"""input_guard (pure Python): joint mapping by name, limits, finite chunks, instruction and image
caps, per-cause log throttling; the default joint contract matches the sim robot's MJCF."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from mix3d_ros import input_guard as ig
from mix3d_ros import transport as tr

NAMES = ig.WX250S_JOINTS


def _mapper():
    return ig.JointMapper(NAMES, ig.WX250S_LOWER, ig.WX250S_UPPER, margin=0.1)


def _q():
    return np.array([0.1, -0.2, 0.3, 0.0, 0.5, -0.6, 0.02, -0.02])


def test_joints_are_mapped_by_name_and_extras_ignored():
    m, q = _mapper(), _q()
    perm = [3, 0, 7, 1, 6, 2, 5, 4]
    np.testing.assert_array_equal(m([NAMES[i] for i in perm], q[perm]), q)
    np.testing.assert_array_equal(m([*NAMES, "pan"], [*q, 9.0]), q)


@pytest.mark.parametrize("names, pos, cause, words", [
    (NAMES[:7], _q()[:7], ig.JOINT_NAMES, "lacks ['right_finger']"),
    (("a",) + NAMES[1:], _q(), ig.JOINT_NAMES, "lacks ['waist']"),
    (NAMES, _q()[:7], ig.JOINT_NAMES, "8 names for 7 positions"),
    (NAMES, np.r_[np.nan, _q()[1:]], ig.NONFINITE_INPUT, "waist=nan"),
    (NAMES, np.r_[_q()[:2], np.inf, _q()[3:]], ig.NONFINITE_INPUT, "elbow=inf"),
    (NAMES, np.r_[1e6, _q()[1:]], ig.OUT_OF_LIMITS, "'waist' = 1e+06"),
    (NAMES, np.r_[_q()[:6], 0.5, -0.02], ig.OUT_OF_LIMITS, "'left_finger'"),
])
def test_bad_joint_states_are_rejected_with_a_cause(names, pos, cause, words):
    with pytest.raises(ig.Rejected) as info:
        _mapper()(names, pos)
    assert info.value.cause == cause and words in str(info.value)


def test_limits_allow_the_margin():
    q = _q()
    q[1] = ig.WX250S_UPPER[1] + 0.09
    _mapper()(NAMES, q)


def test_default_joint_contract_matches_the_sim_robot():
    xml = (Path(__file__).resolve().parents[2] / "sim_bridge" / "sim_bridge" / "assets" / "wx250s_like.xml").read_text()
    ranges = {n: tuple(map(float, r.split())) for n, r in re.findall(r'<joint name="(\w+)"[^>]*range="([^"]+)"', xml)}
    assert tuple(ranges) == NAMES
    assert [r[0] for r in ranges.values()] == list(ig.WX250S_LOWER)
    assert [r[1] for r in ranges.values()] == list(ig.WX250S_UPPER)


def test_nonfinite_chunks_never_reach_the_wire():
    ig.check_finite(np.zeros((16, 7)))
    for bad in (np.nan, np.inf, -np.inf):
        a = np.zeros((16, 7))
        a[3, 2] = bad
        with pytest.raises(ig.Rejected, match="1 non-finite") as info:
            ig.check_finite(a)
        assert info.value.cause == ig.NONFINITE_OUTPUT


def test_policy_io_chunk_msg_refuses_nan():
    torch = pytest.importorskip("torch")
    from types import SimpleNamespace

    from mix3d_core.contract import WIDOWX
    from mix3d_ros.nodes import policy_io

    policy = SimpleNamespace(config=SimpleNamespace(embodiment=WIDOWX))  # what chunk_msg reads
    ok = policy_io.chunk_msg(policy, torch.zeros(1, 4, 7), 5)
    assert len(ok.points) == 4
    with pytest.raises(ig.Rejected):
        policy_io.chunk_msg(policy, torch.full((1, 4, 7), float("nan")), 5)


def test_instruction_caps_chars_then_tokens():
    text, note = ig.cap_instruction("put the carrot on the plate", 1000, 64)
    assert text == "put the carrot on the plate" and note is None
    text, note = ig.cap_instruction("x" * 100_000, 1000, 0)
    assert len(text) == 1000 and "100000 characters (cap 1000)" in note
    words = lambda t: t.split()  # noqa: E731 - a whitespace "tokenizer"
    text, note = ig.cap_instruction("a b c d e f", 1000, 3, tokenize=words, detokenize=" ".join)
    assert text == "a b c" and "6 tokens (cap 3)" in note


def test_image_header_must_describe_its_bytes():
    ig.check_image(4, 3, 12, 3, 36)
    ig.check_image(4, 3, 16, 3, 48)  # padded rows are fine
    for args, words in [((4, 3, 12, 3, 48), "needs 36 bytes, has 48"),   # smaller w*h than data: no crop
                        ((4, 3, 12, 3, 30), "needs 36 bytes, has 30"),
                        ((0, 0, 0, 3, 0), "zero-size image 0x0"),
                        ((4, 3, 8, 3, 24), "row step 8")]:
        with pytest.raises(ig.Rejected, match=re.escape(words)) as info:
            ig.check_image(*args)
        assert info.value.cause == ig.BAD_IMAGE
    with pytest.raises(ig.Rejected, match="over the cap") as info:
        ig.check_image(4000, 4000, 12000, 3, 48_000_000, max_pixels=3840 * 2160)
    assert info.value.cause == ig.OVERSIZE


def test_transport_image_array_rejects_crops_and_zero_size():
    good = tr.image_msg(np.zeros((3, 4, 3), np.uint8), 1)
    assert tr.image_array(good).shape == (3, 4, 3)
    cropped = tr.image_msg(np.zeros((6, 4, 3), np.uint8), 1)
    cropped.height = 3  # header says 4x3, data holds 4x6
    with pytest.raises(ig.Rejected, match="needs 36 bytes, has 72"):
        tr.image_array(cropped)
    empty = tr.msg_type(tr.IMAGE)(header=tr.header(1), height=0, width=0, encoding="rgb8", is_bigendian=0,
                           step=0, data=np.zeros(0, np.uint8))
    with pytest.raises(ig.Rejected, match="zero-size"):
        tr.image_array(empty)


def test_log_throttle_is_per_cause_and_counts_what_it_held_back():
    now = [0.0]
    th = ig.LogThrottle(2.0, clock=lambda: now[0])
    assert th("nan", "a") == "a"
    assert th("nan", "a") is None and th("nan", "a") is None
    assert th("limits", "b") == "b"  # another cause is not hidden by the flood
    now[0] = 2.5
    assert th("nan", "a") == "a [2 more 'nan' since the last report]"
