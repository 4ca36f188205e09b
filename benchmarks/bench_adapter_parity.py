"""Does the joint-space adapter execute what the sim's native mode executes? Success of the scripted
expert on the same seeds, natively (sim_node ee_delta) and through ee_to_joint_node + sim_node in
joint_trajectory mode (the JointTrajectoryController stand-in), with a two-proportion z test.

The expert stands in for the policy because the shipped policy succeeds too rarely for the test
to mean anything (issue 18's fallback). Both modes run live on loopback DDS in real time, one
after the other, on the bundled arm and (when present) on a second robot model.

Usage: python benchmarks/bench_adapter_parity.py --seeds 3 [--robot-xml PATH ...] --out FILE --note TEXT
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
sys.path.insert(0, str(Path(__file__).resolve().parent))

from report_json import emit  # noqa: E402

from mix3d_core.eval.stats import two_proportion_z, wilson_interval  # noqa: E402
from mix3d_ros.graph.expert_drive import drive_expert, summary  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="all", help="comma-separated task ids or 'all'")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per task (default 3)")
    ap.add_argument("--seed-base", type=int, default=1_000_000, help="first seed (held-out range by default)")
    ap.add_argument("--robot-xml", action="append", default=[],
                    help="another robot model to run besides the bundled arm (repeatable)")
    ap.add_argument("--real-time-factor", type=float, default=1.0)
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--note", default="", help="free text stored in the JSON")
    args = ap.parse_args(argv)
    from sim_bridge.tasks import TASKS

    tasks = sorted(TASKS) if args.tasks == "all" else args.tasks.split(",")
    episodes = [(t, args.seed_base + i) for t in tasks for i in range(args.seeds)]
    report = {"benchmark": "adapter_parity", "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
              "note": args.note, "policy": "scripted expert (one-point chunks, one per observation)",
              "seeds": [args.seed_base, args.seed_base + args.seeds - 1], "robots": {}}
    for robot in ["", *args.robot_xml]:
        name = Path(robot).stem if robot else "bundled wx250s_like"
        row = {}
        for mode in ("native", "adapter"):
            t0 = time.monotonic()
            row[mode] = summary(drive_expert(mode, episodes, robot_xml=robot,
                                             real_time_factor=args.real_time_factor))
            row[mode]["wall_s"] = round(time.monotonic() - t0, 1)
            row[mode]["ci95"] = wilson_interval(row[mode]["successes"], row[mode]["episodes"])
        n, a = row["native"], row["adapter"]
        z = two_proportion_z(a["successes"], a["episodes"], n["successes"], n["episodes"])
        row["two_proportion_z"] = round(z, 3)
        row["same_within_test"] = abs(z) < 1.96  # no difference at the 5% level
        row["mean_steps"] = {m: round(sum(r["steps"] for r in row[m]["runs"]) / len(row[m]["runs"]), 2)
                             for m in ("native", "adapter")}
        report["robots"][name] = row
    emit(report, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
