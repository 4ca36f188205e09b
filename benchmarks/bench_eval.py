"""Closed-loop evaluation of the shipped 3D-Mix checkpoint against the `none` baseline (same data,
same training budget) and the scripted expert, on the same held-out seeds.

Runs one `mix3d eval` process per policy in parallel (one torch thread each) and prints one JSON
object: per-task success with Wilson 95% intervals, mean success, episode length, policy latency
and wall time per policy, plus gated-vs-none differences; also writes a markdown table.

    python benchmarks/bench_eval.py --episodes 50 --out runs/bench_eval
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=50, help="held-out seeds per task")
    p.add_argument("--tasks", default="all")
    p.add_argument("--seed-base", type=int, default=1_000_000)
    p.add_argument("--gated", default=str(ROOT / "checkpoints" / "mix3d_tiny_gated"))
    p.add_argument("--none", default=str(ROOT / "checkpoints" / "mix3d_tiny_none"))
    p.add_argument("--out", default=str(ROOT / "runs" / "bench_eval"))
    p.add_argument("--no-expert", action="store_true")
    p.add_argument("--execution", choices=("open_loop", "ensemble"), default=None,
                   help="chunk execution for both policies (default: mix3d eval's)")
    p.add_argument("--execute-steps", type=int, default=None, help="k of open_loop for both policies")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="flow-noise scale for both policies (default: each checkpoint's expert.noise_scale)")
    p.add_argument("--note", default="", help="free text stored in the result")
    args = p.parse_args()

    from mix3d_core.eval.report import markdown_table
    from mix3d_core.eval.stats import difference_interval, two_proportion_z, two_sided_p

    out = Path(args.out)
    jobs = {"3D-Mix (gated)": ["--ckpt", args.gated], "none (base VLA)": ["--ckpt", args.none]}
    if not args.no_expert:
        jobs["scripted expert"] = ["--expert"]
    execution = ([] if args.execution is None else ["--execution", args.execution]) + \
        ([] if args.execute_steps is None else ["--execute-steps", str(args.execute_steps)]) + \
        ([] if args.noise_scale is None else ["--noise-scale", str(args.noise_scale)])
    env = os.environ | {"OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1"}
    procs, t0 = {}, time.perf_counter()
    for i, (label, src) in enumerate(jobs.items()):
        d = out / f"policy{i}"
        cmd = [sys.executable, "-m", "mix3d_core.cli.main", "eval", *src, "--tasks", args.tasks,
               "--episodes", str(args.episodes), "--seed-base", str(args.seed_base), "--out", str(d),
               "--label", label, *(execution if "--ckpt" in src else [])]
        d.mkdir(parents=True, exist_ok=True)
        procs[label] = (subprocess.Popen(cmd, env=env, stdout=open(d / "log.txt", "w"), stderr=subprocess.STDOUT), d)
    summaries = {}
    for label, (proc, d) in procs.items():
        if proc.wait() != 0:
            print(f"eval of {label} failed; see {d / 'log.txt'}", file=sys.stderr)
            return 1
        summaries[label] = json.loads((d / "eval.json").read_text())
    wall = time.perf_counter() - t0
    g, n = summaries["3D-Mix (gated)"], summaries["none (base VLA)"]
    kg = sum(t["successes"] for t in g["tasks"].values())
    kn = sum(t["successes"] for t in n["tasks"].values())
    result = {
        "benchmark": "closed-loop evaluation, held-out seeds",
        "episodes_per_task": args.episodes, "seed_base": args.seed_base,
        "checkpoints": {"3D-Mix (gated)": args.gated, "none (base VLA)": args.none},
        "policies": {label: {k: s[k] for k in ("mean_success_rate", "mean_episode_length", "mean_latency_ms",
                                               "p95_latency_ms", "wall_s", "execution")}
                     | {k: s[k] for k in ("sampling",) if k in s}
                     | {"tasks": {t: {k: v[k] for k in ("successes", "episodes", "success_rate", "ci95",
                                                        "mean_episode_length")}
                                  for t, v in s["tasks"].items()}}
                     for label, s in summaries.items()},
        "gated_minus_none_mean_success": g["mean_success_rate"] - n["mean_success_rate"],
        "gated_minus_none_ci95": difference_interval(kg, len(g["per_episode"]), kn, len(n["per_episode"])),
        "gated_vs_none_z": (z := two_proportion_z(kg, len(g["per_episode"]), kn, len(n["per_episode"]))),
        "gated_vs_none_p_two_sided": two_sided_p(z),
        "wall_s_total": wall,
        "note": args.note,
        "command": "python benchmarks/bench_eval.py " + " ".join(sys.argv[1:]),
    }
    if "scripted expert" in summaries:
        result["gated_over_expert"] = g["mean_success_rate"] / max(summaries["scripted expert"]["mean_success_rate"], 1e-9)
    table = markdown_table(list(summaries.values()))
    (out / "table.md").write_text(table)
    (out / "bench_eval.json").write_text(json.dumps(result, indent=2))
    print(json.dumps(result, indent=2))
    print(table, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
