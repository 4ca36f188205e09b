"""Static checks: the repository layout (docs/architecture.md, "Rooms and imports"), and docker/ (no engine
runs here)."""
from __future__ import annotations

import os
import re
from importlib.metadata import distribution
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]


def test_top_level_layout():
    for d in ("mix3d_core", "mix3d_ros", "sim_bridge", "ros2_ws", "tests", "docker", "benchmarks", ".ci"):
        assert (ROOT / d).is_dir(), d
    assert (ROOT / "README.md").is_file() and os.access(ROOT / ".ci" / "run", os.X_OK)
    for pkg in ("mix3d_core", "mix3d_ros", "sim_bridge"):
        for f in ("package.xml", "setup.py", "setup.cfg", f"resource/{pkg}"):
            assert (ROOT / pkg / f).exists(), f"{pkg}/{f}"
        assert "<build_type>ament_python</build_type>" in (ROOT / pkg / "package.xml").read_text()
        link = ROOT / "ros2_ws" / "src" / pkg
        assert link.is_symlink() and link.resolve() == (ROOT / pkg).resolve()
    msgs = ROOT / "ros2_ws" / "src" / "mix3d_msgs"
    assert "<build_type>ament_cmake</build_type>" in (msgs / "package.xml").read_text()
    assert "rosidl_generate_interfaces" in (msgs / "CMakeLists.txt").read_text()


def test_ci_calls_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert "./scripts/run_tests.sh" in readme and "./scripts/run_tests.sh" in ci
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in ci and "set -euo pipefail" in ci


def _ros_run_targets(command: list[str]) -> tuple[str, str] | None:
    if command[:2] == ["ros2", "run"]:
        return command[2], command[3]
    return None


def test_compose_services_run_declared_executables():
    compose = yaml.safe_load((ROOT / "docker" / "compose.yaml").read_text())
    declared = {pkg: {ep.name for ep in distribution(pkg).entry_points if ep.group == "console_scripts"}
                for pkg in ("mix3d_ros", "sim_bridge")}
    services = compose["services"]
    assert {"sim", "camera", "geometry", "encoder", "action"} <= set(services)
    for name, svc in services.items():
        target = _ros_run_targets(svc["command"])
        assert target, f"service {name} does not use ros2 run"
        pkg, exe = target
        assert exe in declared[pkg], f"service {name}: {pkg} has no executable {exe}"
        env = svc["environment"]
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_dockerfile_builds_on_ros_jazzy_and_colcon():
    text = (ROOT / "docker" / "Dockerfile").read_text()
    assert re.search(r"^FROM ros:jazzy", text, re.M)
    assert "colcon build" in text and "requirements.txt" in text
    for src in re.findall(r"^COPY (\S+)", text, re.M):
        assert (ROOT / src).exists(), f"Dockerfile copies missing path {src}"
