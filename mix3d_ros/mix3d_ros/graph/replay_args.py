"""The arguments of `mix3d replay`, shared by the verb (`mix3d_ros.cli.record`) and
`python -m mix3d_ros.graph.replay`.

A module of its own so that neither of those two imports the other.
"""
from __future__ import annotations

import argparse


def add_replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="episode bag directory (or its .mcap file)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor")
    p.add_argument("--loop", action="store_true", help="start over at the end (until Ctrl-C)")
    p.add_argument("--start-offset", type=float, default=0.0, help="skip the first S seconds of the bag")
    p.add_argument("--topics", nargs="+", default=[], help="replay only these bag topics")
    p.add_argument("--remap", action="append", default=[], metavar="OLD:=NEW",
                   help="publish bag topic OLD on NEW (repeatable)")
    p.add_argument("--clock-hz", type=float, default=50.0,
                   help="rate of the synthesized /clock (bag time); 0 = off")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber on every topic before starting")
    p.add_argument("--delay", type=float, default=0.0, help="pause S seconds before starting")
    p.add_argument("--video", default=None, metavar="OUT.mp4",
                   help="render the bag as an MP4 instead of publishing it: every camera side by side, "
                        "the instruction and the outcome drawn on it (no ROS graph needed)")
