"""The embodiment description (mix3d_core.contract.embodiment): the WidowX spec is today's
constants, specs round-trip through plain JSON, bad specs fail naming the field, and a mismatch
is refused in one line that names both robots."""
from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from dataclasses import replace
from pathlib import Path

import pytest
from embodiment_kit import SO101_JOINTS, SO101_LIKE

from mix3d_core import contract
from mix3d_core.contract import (WIDOWX, WIDOWX_JOINT, ActionSpace, Embodiment, EmbodimentMismatch,
                                 check_compatible, get_embodiment, legacy_embodiment)

REPO = Path(__file__).resolve().parents[3]
MJCF = REPO / "sim_bridge" / "sim_bridge" / "assets" / "wx250s_like.xml"


def test_widowx_spec_is_the_contract_constants():
    assert get_embodiment("widowx_250s_sim") is WIDOWX
    assert WIDOWX.joint_names == ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate",
                                  "left_finger", "right_finger") == contract.JOINT_NAMES
    assert WIDOWX.arm_joint_names == contract.ARM_JOINT_NAMES == contract.JOINT_NAMES[:6]
    assert WIDOWX.gripper_joints == contract.FINGER_JOINT_NAMES == ("left_finger", "right_finger")
    assert WIDOWX.action_names == contract.EE_ACTION_NAMES == contract.ACTION_NAMES == \
        ("ee_x", "ee_y", "ee_z", "ee_roll", "ee_pitch", "ee_yaw", "gripper")
    assert WIDOWX_JOINT.action_names == contract.JOINT_ACTION_NAMES == (*contract.ARM_JOINT_NAMES, "gripper")
    assert contract.action_names("joint_pos") == WIDOWX_JOINT.action_names
    assert WIDOWX.control_dt == contract.CONTROL_DT == 0.2
    assert WIDOWX.camera_names == contract.DEFAULT_CAMERAS == ("primary", "wrist")
    assert WIDOWX.reference_camera == "primary"
    # the 8-D state the policy takes: every joint's position, in joint order
    assert WIDOWX.state_dim == 8 and WIDOWX.state_names == contract.JOINT_NAMES
    assert WIDOWX.action_dim == 7 and WIDOWX.action.kind == "ee_delta" and WIDOWX.action.gripper


def test_widowx_limits_are_the_sims():
    from mix3d_core.processor.actions import GRIPPER_RANGE
    from mix3d_core.robot.safety import SAFETY_PARAMS
    from sim_bridge.config import SimConfig

    ranges = {j.get("name"): tuple(map(float, j.get("range").split()))
              for j in ET.parse(MJCF).iter("joint") if j.get("name")}
    assert {j.name: (j.lower, j.upper) for j in WIDOWX.joints} == {n: ranges[n] for n in WIDOWX.joint_names}
    assert {j.max_velocity for j in WIDOWX.joints} == {SAFETY_PARAMS["max_joint_velocity"][0]}
    assert WIDOWX.gripper_range == GRIPPER_RANGE == (0.0, 1.0)
    sim = SimConfig(render=False)
    assert WIDOWX.action.upper == (sim.max_delta_pos,) * 3 + (sim.max_delta_rot,) * 3 + (1.0,)
    assert WIDOWX.action.lower == tuple(-v for v in WIDOWX.action.upper[:6]) + (0.0,)
    assert [(c.width, c.height) for c in WIDOWX.cameras] == [(sim.image_width, sim.image_height)] * 2
    assert WIDOWX.control_hz == sim.control_hz


@pytest.mark.parametrize("spec", [WIDOWX, WIDOWX_JOINT, SO101_LIKE], ids=lambda s: s.name)
def test_round_trip_through_plain_json(spec):
    text = json.dumps(spec.to_dict())  # plain JSON types only: json.dumps would fail otherwise
    back = Embodiment.from_dict(json.loads(text))
    assert back == spec and back.fingerprint == spec.fingerprint
    assert Embodiment.from_json(spec.to_json()) == spec
    assert replace(spec, control_hz=spec.control_hz * 2).fingerprint != spec.fingerprint


def test_so101_like_spec():
    assert SO101_LIKE.state_dim == 6 and SO101_LIKE.action_dim == 6 and SO101_LIKE.action.kind == "joint_pos"
    assert SO101_LIKE.action_names == SO101_JOINTS and SO101_LIKE.camera_names == ("front", "wrist")
    assert SO101_LIKE.arm_joint_names == SO101_JOINTS[:5]
    assert SO101_LIKE.control_dt == pytest.approx(1 / 30)


def _bad(**change):
    d = WIDOWX.to_dict()
    for key, value in change.items():
        node, *path = key.split(".")
        target = d
        for p in [node, *path][:-1]:
            target = target[int(p)] if isinstance(target, list) else target[p]
        last = [node, *path][-1]
        if isinstance(target, list):
            target[int(last)] = value
        else:
            target[last] = value
    return d


@pytest.mark.parametrize("change,message", [
    ({"colour": "red"}, r"unknown field\(s\) \['colour'\]"),
    ({"control_hz": "fast"}, r'"control_hz": expected float, got "fast"'),
    ({"control_hz": 0}, r"control_hz must be > 0"),
    ({"joints.1.lower": 3.0}, r"JointSpec 'shoulder': lower/upper"),
    ({"joints.1.max_velocity": -1}, r"'shoulder'.max_velocity must be > 0"),
    ({"joints.0.name": "shoulder"}, r"joints names must be unique"),
    ({"state.0.joint": "knee"}, r"state names joints \['knee'\]"),
    ({"state.0.quantity": "torque"}, r"quantity must be one of"),
    ({"action.kind": "torque"}, r"ActionSpace.kind must be one of"),
    ({"action.targets": ["x", "y", "z", "roll", "pitch", "spin"]}, r"ee_delta space must be axes"),
    ({"action.scale": [1.0] * 6}, r"ActionSpace.scale has 6 entries for 7 names"),
    ({"reference_camera": "top"}, r"reference_camera 'top' is not one of its cameras"),
    ({"cameras.1.width": 0}, r"CameraSpec 'wrist': resolution"),
    ({"gripper_range": None}, r"the action has a gripper, so gripper_range is needed"),
    ({"gripper_joints": ["thumb"]}, r"gripper_joints \['thumb'\]"),
])
def test_bad_values_name_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        Embodiment.from_dict(_bad(**change))


def test_missing_field_is_a_value_error():
    d = WIDOWX.to_dict()
    del d["joints"][0]["upper"]
    with pytest.raises(ValueError, match="upper"):
        Embodiment.from_dict(d)
    with pytest.raises(ValueError, match="not valid JSON"):
        Embodiment.from_json("{nope")


def test_action_space_subset_of_axes():
    xyz_g = ActionSpace("ee_delta", ("dx", "dy", "dz", "gripper"), ("x", "y", "z"), True, (1.0,) * 4,
                        (-1.0,) * 4, (1.0,) * 4)
    spec = replace(WIDOWX, name="xyz_gripper", action=xyz_g)
    assert spec.action_dim == 4 and Embodiment.from_json(spec.to_json()) == spec


def test_mismatch_is_one_line_naming_both():
    with pytest.raises(EmbodimentMismatch) as err:
        check_compatible(WIDOWX, SO101_LIKE, "checkpoint ckpt/ on data bags/")
    msg = str(err.value)
    assert "\n" not in msg and "'widowx_250s_sim'" in msg and "'so101_like'" in msg
    assert msg.startswith("checkpoint ckpt/ on data bags/: embodiment")
    assert re.search(r"state 8 \[waist, .*\] vs 6 \[shoulder_pan, .*\]", msg)
    with pytest.raises(EmbodimentMismatch, match=r"action kind ee_delta vs joint_pos"):
        check_compatible(WIDOWX, WIDOWX_JOINT, "x")  # same state, other action space
    with pytest.raises(EmbodimentMismatch, match=r"missing \['wrist'\]"):
        check_compatible(WIDOWX, WIDOWX.with_cameras(["primary"]), "x")
    with pytest.raises(EmbodimentMismatch, match="control rate 5 Hz vs 10 Hz"):
        check_compatible(WIDOWX, replace(WIDOWX, control_hz=10.0), "x")
    # what is compatible: the cameras a policy reads are there; limits differ
    check_compatible(WIDOWX.with_cameras(["primary"]), WIDOWX, "x")
    check_compatible(WIDOWX, WIDOWX.with_cameras(["primary", "wrist", "top"]), "x", cameras=("primary", "wrist"))
    check_compatible(WIDOWX, replace(WIDOWX, name="widowx_real"), "x")


def test_legacy_embodiment():
    assert legacy_embodiment(contract.EE_ACTION_NAMES) is WIDOWX
    assert legacy_embodiment(contract.JOINT_ACTION_NAMES) is WIDOWX_JOINT
    assert legacy_embodiment(contract.EE_ACTION_NAMES, ["top"]).camera_names == ("top",)
    with pytest.raises(ValueError, match="give the embodiment"):
        legacy_embodiment(("a", "b"))


def test_registry_refuses_a_different_spec_under_a_taken_name():
    from mix3d_core.contract import register_embodiment

    assert register_embodiment(WIDOWX) is WIDOWX
    with pytest.raises(ValueError, match="registered already"):
        register_embodiment(replace(WIDOWX, control_hz=10.0))


def test_spec_module_needs_no_torch():
    code = ("import sys; sys.modules['torch'] = None\n"
            "from mix3d_core.contract.embodiment import Embodiment\n"
            "from mix3d_core.contract.robots import WIDOWX\n"
            "assert Embodiment.from_json(WIDOWX.to_json()) == WIDOWX\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_load_embodiment_by_name_or_file(tmp_path):
    import yaml

    from mix3d_core.contract import load_embodiment

    assert load_embodiment("widowx_250s_sim") is WIDOWX
    (tmp_path / "so.json").write_text(SO101_LIKE.to_json())
    (tmp_path / "so.yaml").write_text(yaml.safe_dump(SO101_LIKE.to_dict()))
    assert load_embodiment(str(tmp_path / "so.json")) == SO101_LIKE == load_embodiment(str(tmp_path / "so.yaml"))
    with pytest.raises(ValueError, match="neither a registered name"):
        load_embodiment("nope")
    (tmp_path / "bad.json").write_text(json.dumps({**SO101_LIKE.to_dict(), "control_hz": -1}))
    with pytest.raises(ValueError, match=r"embodiment file .*bad.json: .*control_hz must be > 0"):
        load_embodiment(str(tmp_path / "bad.json"))


def test_data_without_an_embodiment_is_checked_in_one_line():
    from mix3d_core.contract import check_data

    check_data(WIDOWX, "policy_node", joint_names=list(reversed(contract.JOINT_NAMES)) + ["pan"],
               camera_names=["wrist", "primary", "top"], action_names=contract.EE_ACTION_NAMES)
    with pytest.raises(EmbodimentMismatch) as err:
        check_data(SO101_LIKE, "policy_node ckpt/", joint_names=contract.JOINT_NAMES, camera_names=["primary"])
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("policy_node ckpt/: embodiment 'so101_like'")
    assert "lack ['shoulder_pan'," in msg and "cameras ['primary'] lack ['front', 'wrist']" in msg
    check_data(SO101_LIKE, "x", camera_names=["wrist"], needed_cameras=["wrist"])
