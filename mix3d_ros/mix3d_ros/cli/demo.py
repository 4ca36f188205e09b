"""`mix3d demo`: the README's main job, a shipped policy driving the sim robot through live ROS.

Starts recorder_node, sim_node, camera_node and the policy stack (the four-node split graph, or
`policy_node` with --policy-node) as separate processes, runs N episodes round-robin over the
four tasks (held-out seeds, the same `seed_base + 10000 * task_index + i` as `mix3d eval`),
prints each episode's success and policy latency, records each episode as a rosbag2 (MCAP) bag
and renders it as an MP4 (`videos/`, both cameras side by side, instruction and outcome drawn on it),
and ends with a summary, where the bags are and the command that replays one. Every process is
stopped at the end, on an error and on Ctrl-C. The episodes run in lockstep (see
`mix3d_ros.graph.graph_eval`), so success rates match `mix3d eval` on the same seeds.
"""
from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path

logger = logging.getLogger(__name__)

from mix3d_ros.graph.profiles import DEFAULT_CKPT, default_checkpoint  # noqa: F401 - re-exported


def demo_plan(tasks: list[str], episodes: int, seed_base: int) -> list[tuple[str, int]]:
    """Episode i runs tasks[i % len(tasks)] on that task's next held-out seed."""
    from mix3d_core.eval.evaluate import episode_seeds

    per_task = -(-episodes // len(tasks))
    seeds = {t: episode_seeds(i, per_task, seed_base) for i, t in enumerate(tasks)}
    return [(tasks[i % len(tasks)], seeds[tasks[i % len(tasks)]][i // len(tasks)]) for i in range(episodes)]


def register(sub) -> None:
    p = sub.add_parser("demo", help="the main job: the shipped policy runs the sim robot through the live "
                                    "ROS graph, each episode recorded as a bag")
    p.add_argument("--ckpt", default=None, help=f"policy checkpoint directory (default: {DEFAULT_CKPT})")
    p.add_argument("--episodes", type=int, default=8, help="episodes in all, round-robin over the tasks")
    p.add_argument("--tasks", default="all", help="'all' or comma-separated task ids")
    p.add_argument("--policy-node", action="store_true",
                   help="run the policy as one policy_node instead of geometry -> encoder -> action nodes")
    p.add_argument("--out", default=None, help="run folder for bags/, logs/, eval.json (default: "
                                               "runs/demo_<time>)")
    p.add_argument("--seed-base", type=int, default=1_000_000, help="first held-out seed")
    p.add_argument("--max-steps", type=int, default=None, help="episode step limit (default: the sim's, 60)")
    p.add_argument("--execute-steps", type=int, default=None,
                   help="control steps executed per chunk before re-planning (default: the checkpoint's "
                        "expert.execute_steps, else T//2)")
    p.add_argument("--threads", type=int, default=1, help="torch threads per policy process")
    p.add_argument("--real-time-factor", type=float, default=0.0,
                   help="sim speed while executing a chunk (1 = the robot's 5 Hz pacing in the bags); "
                        "0 = as fast as possible. The sim waits for every plan either way (lockstep)")
    p.set_defaults(func=run)


_INTERRUPTED = threading.Event()


def _interrupt(signum, frame) -> None:
    _INTERRUPTED.set()   # remembered: library code (PyAV's callbacks) may swallow the exception
    raise KeyboardInterrupt


def _fmt_ms(x: float | None) -> str:
    return "—" if x is None else f"{x:.0f} ms"


def _episode_video(bag: Path, out: Path) -> Path | None:
    """The episode's MP4 (a failed render is logged; it never ends the demo)."""
    from mix3d_core.data.episode_video import render_episode_video

    try:
        return render_episode_video(bag, out)[0]
    except Exception as exc:  # noqa: BLE001 - a video is a by-product of the run
        logger.warning("no video for %s: %s", bag, exc)
        return None


def run(args: argparse.Namespace) -> int:
    from mix3d_core.eval.chunking import ExecutionConfig
    from mix3d_core.eval.report import markdown_table, write_report
    from mix3d_core.train.collect import parse_tasks
    from mix3d_ros.graph.graph_eval import GraphEvalConfig, ros_summary, run_plan
    from sim_bridge.tasks import TASKS

    ckpt = Path(args.ckpt) if args.ckpt else default_checkpoint()
    if not (ckpt / "config.json").is_file():
        print(f"mix3d demo: no policy checkpoint at '{ckpt}' (a directory with config.json, "
              "model.safetensors, stats.json and mllm/, written by VLAPolicy.save_pretrained or "
              "`mix3d train`); pass one with --ckpt DIR", file=sys.stderr)
        return 2
    if args.episodes < 1:
        print(f"mix3d demo: --episodes must be >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    try:
        # 'all' in the evaluator's order, so task indices (and seeds) are those of `mix3d eval`
        tasks = list(TASKS) if args.tasks.strip() == "all" else parse_tasks(args.tasks)
    except ValueError as exc:
        print(f"mix3d demo: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out or Path("runs") / time.strftime("demo_%Y%m%d_%H%M%S")).resolve()
    graph = "policy_node" if args.policy_node else "split"
    try:
        cfg = GraphEvalConfig(str(ckpt), graph=graph, execution=ExecutionConfig(execute_steps=args.execute_steps),
                              max_steps=args.max_steps, threads=args.threads, real_time_factor=args.real_time_factor,
                              record_dir=str(out / "bags"), log_dir=str(out / "logs"))
    except (ValueError, FileNotFoundError, FileExistsError) as exc:
        print(f"mix3d demo: {exc}", file=sys.stderr)
        return 2
    plan = demo_plan(tasks, args.episodes, args.seed_base)
    print(f"mix3d demo: {len(plan)} episodes of '{ckpt}' through the ROS graph (sim_node, camera_node, "
          f"{'policy_node' if args.policy_node else 'geometry_node -> encoder_node -> action_node'}, "
          f"recorder_node); run folder {out}", flush=True)

    videos: list[Path] = []

    def on_episode(i, r, bag) -> None:
        lat = [1000 * x for x in r.plan_latencies_s]
        mean = sum(lat) / len(lat) if lat else None
        print(f"episode {i + 1}/{len(plan)}  {r.task:<19} seed {r.seed:<8} "
              f"{'SUCCESS' if r.success else 'failure'}  steps {r.steps:>3}  "
              f"latency mean {_fmt_ms(mean)} max {_fmt_ms(max(lat) if lat else None)}  "
              f"({r.wall_s:.1f} s)  bag {bag.name if bag else '—'}", flush=True)
        if bag is not None:
            video = _episode_video(bag, out / "videos" / f"{Path(bag).name}.mp4")
            if video is not None:
                videos.append(video)
                print(f"  video {video}", flush=True)
        if _INTERRUPTED.is_set():
            raise KeyboardInterrupt

    # Ctrl-C and SIGTERM end the run: the graph is stopped and the bags so far are kept
    _INTERRUPTED.clear()
    old = {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
    t0 = time.monotonic()
    try:
        results, bags = run_plan(cfg, plan, on_episode=on_episode)
    except KeyboardInterrupt:
        print("mix3d demo: interrupted; every process was stopped; bags so far in "
              f"{out / 'bags'}", file=sys.stderr)
        return 130
    except (TimeoutError, RuntimeError) as exc:
        print(f"mix3d demo: {exc}", file=sys.stderr)
        return 1
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    wall = time.monotonic() - t0
    summary = ros_summary(results, cfg, label=ckpt.name, seed_base=args.seed_base, bags=bags)
    summary["demo_wall_s"] = wall
    write_report(summary, out)
    print("\n" + markdown_table([summary]))
    ok = sum(r.success for r in results)
    print(f"{ok}/{len(results)} episodes succeeded; wall time {wall:.1f} s; report {out / 'eval.json'}")
    print(f"{len(bags)} episode bags (rosbag2, MCAP) in {out / 'bags'}")
    if videos:
        print(f"{len(videos)} episode videos (MP4, cameras side by side) in {out / 'videos'}")
    if bags:
        print(f"replay one:  mix3d replay {bags[0]}")
        print(f"inspect it:  mix3d bag-info {bags[0]}    (ROS installs: ros2 bag play {bags[0]})")
    return 0
