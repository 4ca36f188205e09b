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


def run(args) -> int:
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv

    from mix3d_core.eval.adapters import ExpertChunkPolicy, VLAPolicyAdapter
    from mix3d_core.eval.chunking import ExecutionConfig
    from mix3d_core.eval.evaluate import evaluate

    tasks = _task_list(args.tasks)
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
        env = SimEnv(SimConfig())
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
