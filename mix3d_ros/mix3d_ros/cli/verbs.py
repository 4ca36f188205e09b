"""`mix3d` verbs that need ROS (registered through the `mix3d.verbs` entry-point group)."""
from __future__ import annotations


def register_plumbing_check(sub) -> None:
    p = sub.add_parser("plumbing-check",
                       help="pass a tensor and an image between two ROS processes on loopback")
    p.add_argument("--timeout", type=float, default=20.0)
    p.set_defaults(func=lambda args: __import__("mix3d_ros.graph.plumbing", fromlist=["main"]).main(
        ["--timeout", str(args.timeout)]))
