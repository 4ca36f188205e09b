"""How well does the shape readout of the frozen object head give an elongated source's yaw?

For held-out scenes of the three tasks with an elongated source (spoon, carrot, eggplant), runs a
policy checkpoint's frozen VGGT and object head on the first observation (`mix3d eval`'s seeds:
base + 10000 * task index + i), computes the primary view's `mask_shape` at several sharpening
powers and carries its axis onto the table with `lifted_axis` (what PolicyConfig.geo_objects_shape
feeds the object tokens), and scores the axis's world yaw against the source's, modulo 180 degrees.
Baselines in the same run: always yaw 0 (the gripper's home yaw, where a policy that ignores the
orientation grasps) and chance (45 degrees median for a uniform guess).

    python benchmarks/bench_object_shape.py --ckpt checkpoints/mix3d_tiny_gated --episodes 24 --out FILE

Not a product feature: the sim is read for the true yaw, which a real robot does not have.
"""
from __future__ import annotations

import argparse
import datetime
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_json import emit  # noqa: E402

ELONGATED_TASKS = ("spoon_on_towel", "carrot_on_plate", "eggplant_in_basket")


def yaw_error_deg(pred: float, true: float) -> float:
    """|pred - true| modulo 180 degrees (an axis has no sign), in [0, 90]."""
    d = (pred - true + np.pi / 2) % np.pi - np.pi / 2
    return float(abs(np.degrees(d)))


def score(errors: list[float]) -> dict:
    e = np.asarray(errors, dtype=float)
    return {"median_deg": round(float(np.median(e)), 1), "mean_deg": round(float(e.mean()), 1),
            "within_20deg": round(float((e < 20).mean()), 3), "n": int(e.size)}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ckpt", required=True, help="policy checkpoint with object tokens and the lift")
    p.add_argument("--episodes", type=int, default=24, help="held-out scenes per task")
    p.add_argument("--seed-base", type=int, default=1_000_000)
    p.add_argument("--powers", type=float, nargs="+", default=[1.0, 4.0, 16.0],
                   help="mask sharpening powers to compare (the policy uses models.object_tokens.SHAPE_POWER)")
    p.add_argument("--out", default=None)
    p.add_argument("--note", default="")
    args = p.parse_args()

    import torch

    from mix3d_core.eval.adapters import VLAPolicyAdapter
    from mix3d_core.models.object_tokens import SHAPE_POWER, heatmap_summary, lifted_axis, mask_shape
    from mix3d_core.policy import VLAPolicy
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.objects import OBJECTS
    from sim_bridge.tasks import TASKS, object_yaw

    torch.set_num_threads(1)
    vla = VLAPolicy.from_pretrained(args.ckpt)
    objects = vla.geo_objects
    if objects is None or objects.lift is None:
        raise SystemExit(f"{args.ckpt}: needs object tokens with the lift (PolicyConfig.geo_objects, geo_objects_lift)")
    policy, seen = VLAPolicyAdapter(vla), {}
    objects.head.register_forward_hook(lambda mod, inp, out: seen.update(mask=out[0].detach(), centre=out[1].detach()))
    env = SimEnv(SimConfig(render_depth=False))
    names, t0, results = list(OBJECTS), time.perf_counter(), {}
    for task in ELONGATED_TASKS:
        k, source = list(TASKS).index(task), TASKS[task].source
        o = names.index(source)
        errs: dict[str, list[float]] = {f"power_{pw:g}": [] for pw in args.powers}
        errs["home_yaw_0"] = []
        for i in range(args.episodes):
            seed = args.seed_base + 10_000 * k + i
            obs = env.reset(task, seed)
            policy.reset(task, env.instruction, seed)
            policy.plan(obs)  # one forward: the hook keeps the head's outputs
            true = object_yaw(env.data, env.index, source)
            uv = heatmap_summary(seen["centre"], seen["mask"], objects.grid)[:, 0, :, :2]  # [1, O, 2] primary view
            for pw in args.powers:
                axis = lifted_axis(objects.lift, uv, mask_shape(seen["mask"], objects.grid, power=pw)[:, 0])[0, o]
                errs[f"power_{pw:g}"].append(yaw_error_deg(0.5 * float(torch.atan2(axis[1], axis[0])), true))
            errs["home_yaw_0"].append(yaw_error_deg(0.0, true))
        results[task] = {name: score(e) for name, e in errs.items()}
        print(f"{task}: " + ", ".join(f"{n} {r['median_deg']}" for n, r in results[task].items()), file=sys.stderr)
    env.close()
    emit({"benchmark": "object_shape", "date": datetime.date.today().isoformat(), "ckpt": args.ckpt,
          "policy_power": SHAPE_POWER, "episodes_per_task": args.episodes, "seed_base": args.seed_base,
          "baseline": "home_yaw_0 (always yaw 0) and chance (median 45 degrees)", "results": results,
          "wall_s": round(time.perf_counter() - t0, 1), "note": args.note,
          "command": " ".join(["python", "benchmarks/bench_object_shape.py", *sys.argv[1:]])}, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
