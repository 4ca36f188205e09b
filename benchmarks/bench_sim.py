"""Sim bridge benchmark: env step with 2 RGB cameras at 224 (goal <= 40 ms), physics-only step,
render per camera, scripted-expert success over N seeds per task, and sim_node's real-time factor.
Prints one JSON object; each figure is paired with its baseline/goal and the ratio."""
from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402

from sim_bridge.config import SimConfig  # noqa: E402
from sim_bridge.env import SimEnv  # noqa: E402
from sim_bridge.expert import ScriptedExpert, run_expert_episode  # noqa: E402
from sim_bridge.tasks import TASKS  # noqa: E402

STEP_GOAL_MS = 40.0
EXPERT_GOAL = 0.9


_BEST: dict[str, float] = {}


def _median_ms(fn, n: int, key: str = "") -> float:
    """Median wall time in ms; the best run is kept too, since a shared 2-core box is noisy."""
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    if key:
        _BEST[key] = float(np.min(times) * 1e3)
    return float(np.median(times) * 1e3)


def _expert_actions(env: SimEnv, n: int) -> list[np.ndarray]:
    """A realistic action stream (the expert's), replayed identically for every timing."""
    obs = env.reset("carrot_on_plate", 0)
    expert = ScriptedExpert(env)
    expert.reset()
    out = []
    for _ in range(n):
        a = expert.act(obs)
        out.append(a)
        obs, _, _ = env.step(a)
    return out


def bench_steps(n: int) -> dict:
    rgb = SimEnv(SimConfig(render_depth=False))
    phys = SimEnv(SimConfig(render=False))
    actions = _expert_actions(phys, n)
    res = {}
    for name, env in (("rgb2_224", rgb), ("physics_only", phys)):
        env.reset("carrot_on_plate", 0)
        it = iter(actions)
        res[name] = _median_ms(lambda: env.step(next(it)), n, key=name)
    cams = {}
    for cam in ("primary", "wrist"):
        solo = SimEnv(SimConfig(render_depth=False, cameras=(cam,)))
        solo.reset("carrot_on_plate", 0)
        cams[cam] = _median_ms(solo.render, n)
        solo.close()
    depth = SimEnv(SimConfig(render_depth=True, cameras=("primary",)))
    depth.reset("carrot_on_plate", 0)
    rgbd = _median_ms(depth.render, n)
    depth.close()
    rgb.close()
    phys.close()
    return {
        "env_step_2rgb_224_ms": res["rgb2_224"], "env_step_goal_ms": STEP_GOAL_MS,
        "env_step_vs_goal_ratio": res["rgb2_224"] / STEP_GOAL_MS,
        "physics_step_ms": res["physics_only"],
        "physics_share_of_step": res["physics_only"] / res["rgb2_224"],
        "render_rgb_224_ms": cams, "render_rgbd_224_primary_ms": rgbd,
        "depth_cost_ratio_vs_rgb": rgbd / cams["primary"],
        "env_step_2rgb_224_best_ms": _BEST["rgb2_224"], "physics_step_best_ms": _BEST["physics_only"],
    }


def bench_expert(seeds: int) -> dict:
    env = SimEnv(SimConfig(render=False))
    out, t0 = {}, time.perf_counter()
    for task in TASKS:
        results = [run_expert_episode(env, task, s) for s in range(seeds)]
        out[task] = {"success_rate": sum(r[0] for r in results) / seeds,
                     "mean_steps": float(np.mean([r[1] for r in results]))}
    env.close()
    rates = [v["success_rate"] for v in out.values()]
    return {"expert": out, "expert_seeds_per_task": seeds, "expert_goal": EXPERT_GOAL,
            "expert_min_vs_goal_ratio": min(rates) / EXPERT_GOAL, "expert_wall_s": time.perf_counter() - t0}


def bench_node(seconds: float) -> dict:
    try:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from sim_bridge.ros.sim_node import SimNode
    except ImportError as err:
        return {"node_rtf_error": f"sim_node unavailable: {err}"}
    out = {}
    for requested in (1.0, 0.0):  # real time (the default), then as fast as possible
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = SimNode(context=ctx, real_time_factor=requested, max_steps=10 ** 6)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        sim0, wall0 = node.sim_time, time.monotonic()
        node.start()
        while time.monotonic() - wall0 < seconds:
            ex.spin_once(timeout_sec=0.05)
        achieved = (node.sim_time - sim0) / (time.monotonic() - wall0)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        key = "node_rtf_realtime" if requested > 0 else "node_rtf_max"
        out[key] = achieved
    out["node_rtf_realtime_vs_requested_ratio"] = out["node_rtf_realtime"] / 1.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=40, help="timed env steps per measurement")
    ap.add_argument("--seeds", type=int, default=50, help="expert seeds per task")
    ap.add_argument("--node-seconds", type=float, default=6.0)
    args = ap.parse_args()
    result = {"mujoco_gl": os.environ.get("MUJOCO_GL"), "image_size": 224,
              "load_average_1min_at_start": os.getloadavg()[0], "cpu_count": os.cpu_count()}
    result.update(bench_steps(args.steps))
    result.update(bench_expert(args.seeds))
    result.update(bench_node(args.node_seconds))
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
