"""The discovery rule (docs/networking.md): nodes respect the environment as ROS does, and only
the tools that start a whole graph default it to loopback."""
from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# the code a node runs: every node module of the two ROS packages and what they import to spin
NODE_CODE = [*sorted((ROOT / "mix3d_ros" / "mix3d_ros" / "nodes").glob("*.py")),
             *sorted((ROOT / "sim_bridge" / "sim_bridge").rglob("*.py")),
             ROOT / "mix3d_ros" / "mix3d_ros" / "spin.py", ROOT / "mix3d_ros" / "mix3d_ros" / "estop.py"]
# the tools that start a graph: each sets LOCALHOST for what it starts, unless already set
GRAPH_TOOLS = ["mix3d_ros/mix3d_ros/graph/launcher.py", "mix3d_ros/mix3d_ros/graph/graph_eval.py",
               "mix3d_ros/mix3d_ros/graph/collect_live.py", "mix3d_ros/mix3d_ros/graph/plumbing.py",
               "scripts/env.sh"]


def test_no_node_sets_discovery_or_domain_itself():
    offenders = [str(p.relative_to(ROOT)) for p in NODE_CODE
                 if "ROS_AUTOMATIC_DISCOVERY_RANGE" in p.read_text() or "ROS_DOMAIN_ID" in p.read_text()]
    assert NODE_CODE and offenders == [], f"nodes must respect the environment as ROS does: {offenders}"


def test_graph_tools_default_to_localhost_without_overriding_the_user():
    for rel in GRAPH_TOOLS:
        text = (ROOT / rel).read_text()
        assert "LOCALHOST" in text, rel
        # a default, not a force: setdefault in Python, ${VAR:-...} in the shell script
        assert 'setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")' in text or \
            '"${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"' in text, rel
