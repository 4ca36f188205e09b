"""`mix3d eval`: closed-loop rollouts of a checkpoint (or the scripted expert) on held-out seeds."""
from __future__ import annotations

import json
import logging
from pathlib import Path

logger = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser(
        "eval", help="closed-loop evaluation in the sim: per-task success with 95%% CIs",
        description="Roll a policy out on held-out seeds (seed_base + 10000*task_index + i) and "
                    "write eval.json and eval.md (per-task success, Wilson 95%% CI, episode length, "
                    "policy latency).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--ckpt", help="policy checkpoint directory (VLAPolicy.save_pretrained)")
    src.add_argument("--expert", action="store_true", help="evaluate the scripted expert instead")
    p.add_argument("--tasks", default="all", help="'all' or comma-separated task ids")
    p.add_argument("--episodes", type=int, default=10, help="episodes per task")
    p.add_argument("--seed-base", type=int, default=1_000_000,
                   help="first evaluation seed (must not overlap the training seeds)")
    p.add_argument("--out", required=True, help="output directory for eval.json / eval.md / videos")
    p.add_argument("--execution", choices=["open_loop", "ensemble"], default="open_loop",
                   help="chunk execution: open-loop k of T actions, or temporal ensembling")
    p.add_argument("--execute-steps", type=int, default=None, help="k for open_loop (default T//2)")
    p.add_argument("--ensemble-decay", type=float, default=0.1)
    p.add_argument("--num-steps", type=int, default=None, help="denoising steps (default: config)")
    p.add_argument("--video", type=int, default=0, help="record MP4s of the first N episodes per task")
    p.add_argument("--label", default=None, help="column label in the report")
    p.add_argument("--device", default="cpu")
    p.add_argument("--mode", choices=["inprocess", "ros"], default="inprocess",
                   help="inprocess: env + policy in this process; ros: sim_node + the policy nodes as "
                        "separate processes on a live ROS graph, in lockstep (needs mix3d_ros)")
    p.add_argument("--graph", choices=["split", "policy_node"], default="split",
                   help="ros mode: geometry -> encoder -> action nodes, or one policy_node")
    p.set_defaults(func=run)


def _task_list(spec: str) -> list[str]:
    from sim_bridge.tasks import TASKS

    if spec == "all":
        return list(TASKS)
    tasks = [t.strip() for t in spec.split(",") if t.strip()]
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise SystemExit(f"mix3d eval: unknown task(s) {unknown}; choose from {sorted(TASKS)}")
    return tasks


def _run_ros(args, tasks: list[str]) -> int:
    """The ROS graph runs in a child process, so this process never imports rclpy."""
    import importlib.util
    import subprocess
    import sys

    if args.expert:
        raise SystemExit("mix3d eval: --mode ros needs --ckpt (the scripted expert reads the sim's "
                         "privileged state and has no ROS node)")
    if args.execution != "open_loop" or args.video or args.device != "cpu":
        raise SystemExit("mix3d eval: --mode ros supports open-loop execution on CPU without --video "
                         "(the robot side replaces chunks; it does not blend them)")
    missing = [m for m in ("rclpy", "mix3d_ros") if importlib.util.find_spec(m) is None]
    if missing:
        raise SystemExit(f"mix3d eval: --mode ros needs {' and '.join(missing)} (ROS 2 Jazzy and "
                         "`pip install -e mix3d_ros`; scripts/bootstrap.sh sets both up)")
    if not Path(args.ckpt).is_dir():
        raise SystemExit(f"mix3d eval: checkpoint directory '{args.ckpt}' does not exist")
    cmd = [sys.executable, "-m", "mix3d_ros.graph_eval", "--ckpt", args.ckpt, "--tasks", ",".join(tasks),
           "--episodes", str(args.episodes), "--seed-base", str(args.seed_base), "--out", args.out,
           "--graph", args.graph]
    if args.execute_steps is not None:
        cmd += ["--execute-steps", str(args.execute_steps)]
    if args.num_steps is not None:
        cmd += ["--num-steps", str(args.num_steps)]
    if args.label:
        cmd += ["--label", args.label]
    return subprocess.call(cmd)


def run(args) -> int:
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    from mix3d_core.eval.adapters import ExpertChunkPolicy, VLAPolicyAdapter
    from mix3d_core.eval.chunking import ExecutionConfig
    from mix3d_core.eval.evaluate import evaluate

    tasks = _task_list(args.tasks)
    if args.mode == "ros":
        return _run_ros(args, tasks)
    execution = ExecutionConfig(mode=args.execution, execute_steps=args.execute_steps,
                                ensemble_decay=args.ensemble_decay)
    training_seeds = None
    if args.expert:
        env = SimEnv(SimConfig(render=args.video > 0))
        policy, label = ExpertChunkPolicy(env), args.label or "scripted expert"
    else:
        from mix3d_core.policy import VLAPolicy

        ckpt = Path(args.ckpt)
        vla = VLAPolicy.from_pretrained(ckpt)
        env = SimEnv(SimConfig(render_depth=False))  # the policy reads RGB only
        policy, label = VLAPolicyAdapter(vla, num_steps=args.num_steps, device=args.device), \
            args.label or ckpt.name
        meta = ckpt / "training.json"
        if meta.is_file():
            training_seeds = json.loads(meta.read_text()).get("data_seeds")
    summary = evaluate(env, policy, tasks, args.episodes, args.seed_base, execution=execution,
                       label=label, out_dir=args.out, video_episodes=args.video,
                       training_seeds=training_seeds)
    env.close()
    print((Path(args.out) / "eval.md").read_text())
    print(f"mean success {100 * summary['mean_success_rate']:.1f}% over {summary['episodes']} episodes; "
          f"report in {args.out}/eval.json")
    return 0
