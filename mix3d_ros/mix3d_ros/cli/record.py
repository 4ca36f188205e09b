"""`mix3d record` and `mix3d replay` (registered through the `mix3d.verbs` entry-point group)."""
from __future__ import annotations

import argparse

from mix3d_ros.graph.replay_args import add_replay_arguments


def _record(args: argparse.Namespace) -> int:
    from mix3d_ros.nodes import recorder_node

    params = {
        "out_dir": args.out,
        "cameras": "[" + ",".join(args.cameras) + "]",
        "split_episodes": str(not args.no_split).lower(),
        "chunk_size": str(args.chunk_size),
        "flush_interval": str(args.flush_interval),
        "queue_depth": str(args.queue_depth),
        "reorder_window": str(args.reorder_window),
        "preroll": str(args.preroll),
    }
    if args.topics:
        params["extra_topics"] = "[" + ",".join(args.topics) + "]"
    ros_args = ["--ros-args"]
    for name, value in params.items():
        ros_args += ["-p", f"{name}:={value}"]
    if args.use_sim_time:
        ros_args += ["-p", "use_sim_time:=true"]
    return recorder_node.main(ros_args)


def register_record(sub) -> None:
    p = sub.add_parser("record", help="record the robot-boundary topics, one rosbag2 (MCAP) bag per episode")
    p.add_argument("--out", required=True, help="folder the episode bags go to (created if needed)")
    p.add_argument("--cameras", nargs="+", default=["primary", "wrist"], help="camera names")
    p.add_argument("--topics", nargs="+", default=[], help="more topics to record")
    p.add_argument("--no-split", action="store_true",
                   help="one bag for the whole run instead of one per episode")
    p.add_argument("--chunk-size", type=int, default=1 << 20, help="bytes per MCAP chunk")
    p.add_argument("--flush-interval", type=float, default=1.0,
                   help="seconds between chunk flushes at most (bounds what a crash loses)")
    p.add_argument("--queue-depth", type=int, default=100, help="subscription queue depth")
    p.add_argument("--reorder-window", type=float, default=0.3,
                   help="seconds messages wait so they are written in receive order")
    p.add_argument("--preroll", type=float, default=0.5,
                   help="sensor messages up to S seconds before an episode START join it")
    p.add_argument("--use-sim-time", action="store_true", help="stamp messages with /clock time")
    p.set_defaults(func=_record)


def register_replay(sub) -> None:
    p = sub.add_parser("replay", help="publish a recorded episode bag with its original timing")
    add_replay_arguments(p)
    p.set_defaults(func=_replay)


def _replay(args: argparse.Namespace) -> int:
    from mix3d_ros.graph import replay  # rclpy: loaded only when the verb runs

    return replay.run(args)
