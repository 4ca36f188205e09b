"""The robot-boundary contract (mix3d_core.contract) is the single source of topic names, QoS
profiles and the typestore: an AST scan of the packages finds no copy elsewhere."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from mix3d_core import contract
from mix3d_core.contract import qos as contract_qos

REPO = Path(__file__).resolve().parents[2]
PACKAGES = (REPO / "mix3d_core" / "mix3d_core", REPO / "mix3d_ros" / "mix3d_ros", REPO / "sim_bridge" / "sim_bridge")
CONTRACT = REPO / "mix3d_core" / "mix3d_core" / "contract"
# the one ROS-side place a contract profile becomes an rclpy QoSProfile
QOS_CONVERTER = REPO / "mix3d_ros" / "mix3d_ros" / "qos_bridge.py"
TOPICS = {v for k, v in vars(contract.topics).items() if k.endswith("_TOPIC") and isinstance(v, str)}


def _sources():
    for root in PACKAGES:
        for path in sorted(root.rglob("*.py")):
            yield path, ast.parse(path.read_text(), filename=str(path))


def _docstrings(tree) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                ids.add(id(body[0].value))
    return ids


def _called(tree, name: str) -> list[int]:
    """Lines calling ``name(...)`` or ``<anything>.name(...)``."""
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and
            ((isinstance(n.func, ast.Name) and n.func.id == name) or
             (isinstance(n.func, ast.Attribute) and n.func.attr == name))]


def test_scan_sees_the_packages():
    paths = [p for p, _ in _sources()]
    assert len(paths) > 50 and CONTRACT / "topics.py" in paths and QOS_CONVERTER in paths


def test_topic_names_are_spelled_only_in_the_contract():
    assert {"/mix3d/action_chunk", "/joint_states", "/clock", "/mix3d/episode"} <= TOPICS
    offenders = []
    for path, tree in _sources():
        if CONTRACT in path.parents:
            continue
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docs:
                if node.value.startswith(("/mix3d/", "/camera/")) or node.value in TOPICS:
                    offenders.append(f"{path.relative_to(REPO)}:{node.lineno}: {node.value!r}")
    assert not offenders, "topic names outside mix3d_core.contract:\n" + "\n".join(offenders)


def test_rclpy_qos_profiles_are_built_only_by_the_converter():
    offenders = []
    for path, tree in _sources():
        lines = _called(tree, "QoSProfile")
        names = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
        if path != QOS_CONVERTER and (lines or "qos_profile_sensor_data" in names):
            offenders.append(f"{path.relative_to(REPO)}:{lines or 'imports qos_profile_sensor_data'}")
    assert not offenders, "QoS profiles built outside mix3d_ros.qos_bridge.to_rclpy: " + ", ".join(offenders)


def test_one_typestore():
    makers = []
    for path, tree in _sources():
        # (a typestore's `register` is always fed by get_types_from_msg)
        for name in ("get_typestore", "get_types_from_msg"):
            if _called(tree, name) and CONTRACT not in path.parents:
                makers.append(f"{path.relative_to(REPO)}: {name}")
    assert not makers, "typestores made outside mix3d_core.contract.typestore: " + ", ".join(makers)
    assert contract.mix3d_typestore() is contract.mix3d_typestore()
    for typename in contract.MIX3D_MSGS:
        assert typename in contract.mix3d_typestore().types


def test_no_sim_bridge_or_rclpy_in_the_contract():
    for path in CONTRACT.glob("*.py"):
        tree = ast.parse(path.read_text())
        mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        mods |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {m for m in mods if m.split(".")[0] in ("rclpy", "sim_bridge", "mix3d_ros")}, path


def test_qos_table():
    assert contract_qos.for_topic(contract.image_topic("primary")) == contract_qos.SENSOR_DATA
    assert contract_qos.for_topic(contract.camera_info_topic("wrist")) == contract_qos.SENSOR_DATA
    assert contract_qos.for_topic(contract.ACTION_TOPIC) == contract_qos.QosSpec(depth=1)
    assert contract_qos.for_topic(contract.INSTRUCTION_TOPIC).latched and contract_qos.for_topic(contract.EPISODE_TOPIC).latched
    assert contract_qos.for_topic(contract.CLOCK_TOPIC).reliable  # see the comment in contract/qos.py
    assert contract_qos.for_topic("/some/other") == contract_qos.DEFAULT
    assert contract_qos.from_bag(contract_qos.to_bag(contract_qos.EPISODE)) == contract_qos.EPISODE
    with pytest.raises(ValueError, match="depth"):
        contract_qos.QosSpec(depth=0)
    with pytest.raises(ValueError, match="reliability"):
        contract_qos.QosSpec(reliability="sometimes")


def test_codec_round_trip_through_cdr():
    import numpy as np

    chunk = np.arange(14, dtype=np.float64).reshape(2, 7)  # [T, d_a]
    msg = contract.action_chunk_msg(chunk, 1_500_000_000)
    back = contract.deserialize(contract.serialize(msg, contract.TRAJECTORY), contract.TRAJECTORY)
    np.testing.assert_array_equal(contract.action_chunk_to_array(back), chunk)
    assert list(back.joint_names) == list(contract.EE_ACTION_NAMES)
    assert contract.duration_s(back.points[1].time_from_start) == pytest.approx(contract.CONTROL_DT)
    assert contract.stamp_ns(back.header.stamp) == 1_500_000_000
    rgb = np.random.default_rng(0).integers(0, 256, (3, 5, 3), dtype=np.uint8)  # [H, W, 3]
    img = contract.deserialize(contract.serialize(contract.image_msg(rgb, 7), contract.IMAGE), contract.IMAGE)
    np.testing.assert_array_equal(contract.image_to_rgb(img), rgb)
    assert contract.action_names("joint_pos")[-1] == contract.GRIPPER
    with pytest.raises(ValueError, match="control mode"):
        contract.action_names("torque")
