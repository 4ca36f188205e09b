"""`mix3d collect`: scripted-expert episodes from the sim, written as bags."""
from __future__ import annotations

import sys

from mix3d_core.envs import DEFAULT_ENVIRONMENT as DEFAULT_ENV


def register(sub) -> None:
    p = sub.add_parser("collect", help="record scripted-expert episodes from the sim as bags")
    p.add_argument("--env", default=DEFAULT_ENV,
                   help="environment (a `mix3d.environments` entry point; sim_bridge registers 'mujoco')")
    p.add_argument("--tasks", default="all", help="'all' or a comma list of task ids")
    p.add_argument("--episodes", type=int, required=True, help="episodes per task")
    p.add_argument("--out", required=True, help="directory for the episode bags")
    p.add_argument("--seed", type=int, default=0, help="first seed (episode i of a task uses seed + i)")
    p.add_argument("--image-size", type=int, default=224, help="camera width = height (pixels)")
    p.add_argument("--max-steps", type=int, default=None, help="episode step limit (default: the sim's)")
    p.add_argument("--perturb-prob", type=float, default=0.0, metavar="P",
                   help="recovery demos: kick the executed action on this fraction of the steps where the "
                        "expert allows it (free moves, descents well above the object), recording the "
                        "expert's own action as the label; 0 (default) records plain demos")
    p.add_argument("--perturb-radius", type=float, default=0.03, metavar="M",
                   help="largest horizontal kick in metres (vertical: a third of it); default 0.03")
    p.add_argument("--driver-policy", default=None, metavar="CKPT",
                   help="policy-in-the-loop demos (DAgger-style): this policy checkpoint executes a "
                        "fraction of the steps where the expert allows it, the bag records the expert's "
                        "action as the label at every step. Exclusive with --perturb-prob")
    p.add_argument("--driver-prob", type=float, default=0.5, metavar="P",
                   help="with --driver-policy: chance that such a step is the policy's (default 0.5)")
    p.add_argument("--driver-execute-steps", type=int, default=None, metavar="K",
                   help="with --driver-policy: actions of each chunk executed before the policy re-plans "
                        "(default: the checkpoint's, else T // 2)")
    p.add_argument("--live", action="store_true",
                   help="run sim_node + expert + recorder on a real ROS graph (needs mix3d_ros)")
    p.set_defaults(func=run)


def run(args) -> int:
    from mix3d_core.train.collect import collect, parse_tasks
    from mix3d_core.train.perturb import PerturbConfig

    try:
        tasks = parse_tasks(args.tasks, args.env)
        perturb = PerturbConfig(args.perturb_prob, args.perturb_radius)
    except ValueError as exc:
        print(f"mix3d collect: {exc}", file=sys.stderr)
        return 2
    if args.live and (perturb.enabled or args.driver_policy):
        print("mix3d collect: --perturb-prob and --driver-policy are in-process only (the live expert "
              "node executes its own actions)", file=sys.stderr)
        return 2
    if args.live:
        if args.env != DEFAULT_ENV:
            print(f"mix3d collect: --live runs the MuJoCo sim_node, not environment {args.env!r}", file=sys.stderr)
            return 2
        # The ROS side runs in a child process: the mix3d process itself never imports rclpy.
        import subprocess

        cmd = [sys.executable, "-m", "mix3d_ros.graph.collect_live", "--tasks", ",".join(tasks),
               "--episodes", str(args.episodes), "--out", args.out, "--seed", str(args.seed),
               "--image-size", str(args.image_size)]
        if args.max_steps:
            cmd += ["--max-steps", str(args.max_steps)]
        return subprocess.call(cmd)
    try:
        driver = _driver(args) if args.driver_policy else None
        records = collect(tasks, args.episodes, args.out, seed=args.seed,
                          image_size=args.image_size, max_steps=args.max_steps, environment=args.env,
                          perturb=perturb, driver=driver)
    except (ValueError, FileExistsError, FileNotFoundError) as exc:
        print(f"mix3d collect: {exc}", file=sys.stderr)
        return 2
    ok = sum(r.success for r in records)
    print(f"collected {len(records)} episodes ({ok} successful) into {args.out}")
    return 0


def _driver(args):
    """The --driver-policy checkpoint as a `PolicyDriver` (its own sampling settings)."""
    from pathlib import Path

    from mix3d_core.eval.adapters import VLAPolicyAdapter
    from mix3d_core.policy import VLAPolicy
    from mix3d_core.train.policy_driver import DriverConfig, PolicyDriver

    cfg = DriverConfig(args.driver_prob, args.driver_execute_steps)  # checked before the weights load
    return PolicyDriver(VLAPolicyAdapter(VLAPolicy.from_pretrained(args.driver_policy)), cfg,
                        name=Path(args.driver_policy).name)
