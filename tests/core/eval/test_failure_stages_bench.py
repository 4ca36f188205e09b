"""benchmarks/bench_failure_stages.py: with --track-lift the tap reads what the policy's object lift
computed and the summary splits plans by the gripper's distance to the source; success is binned by
the lift's first-plan error and by the grasp attempt's yaw error; attempts are sorted by which way
the wrist turned, and the scripted expert's recorded turn is the one it needed."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.vggt.object_lift import ObjectLift


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_failure_stages")


def test_lift_summary_splits_plans_near_and_far(bench):
    plans = [(0.20, 1.0), (0.15, 3.0), (0.05, 5.0), (0.02, 9.0), (0.01, 7.0)]  # (distance m, error cm)
    s = bench.lift_summary(plans, near_m=0.08)
    assert s == {"lift_err_cm": 5.0, "lift_err_cm_near": 7.0, "lift_err_cm_far": 2.0, "n_plans": 5, "n_plans_near": 3}
    assert bench.lift_summary([], 0.08) == {}


def test_the_tap_sees_the_lifts_output_and_refuses_a_policy_without_one(bench):
    lift = ObjectLift.unfitted(3)
    with torch.no_grad():
        lift.weights[:, 0] = torch.tensor([[1.0, 2.0, 3.0]])  # constant term: object k at (1, 2, 3)
        lift.fitted[:] = True
    holder = torch.nn.Module()
    holder.geo_objects = torch.nn.Module()
    holder.geo_objects.lift = lift
    tap = bench.LiftTap(holder)
    lift.normalised(torch.rand(1, 3, 2))  # what GeoObjectTokens calls
    assert tap.last.shape == (3, 3) and tap.last[1].tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(SystemExit, match="no object lift"):
        bench.LiftTap(torch.nn.Module())


def test_success_is_binned_by_the_lifts_error_at_the_first_plan(bench):
    def row(first_err, ok):  # later plans must not count: they come after the arm moved
        return {"success": ok, "plans": [(0.2, first_err), (0.01, 50.0)]}

    rows = [row(0.2, True), row(0.4, False), row(0.7, True), row(1.5, False), row(1.9, False), row(3.0, True)]
    s = bench.by_first_lift_error(rows)
    assert s["bins"] == {"0-0.5cm": {"episodes": 2, "successes": 1, "success": 0.5},
                         "0.5-1cm": {"episodes": 1, "successes": 1, "success": 1.0},
                         "1-2cm": {"episodes": 2, "successes": 0, "success": 0.0},
                         ">=2cm": {"episodes": 1, "successes": 1, "success": 1.0}}
    assert s["median_first_err_cm_success"] == 0.7 and s["median_first_err_cm_failure"] == 1.5
    assert bench.by_first_lift_error([{"success": True, "plans": []}]) == {}


def test_the_hold_returns_the_first_plans_lift_until_reset_while_the_tap_sees_the_live_one(bench):
    lift = ObjectLift.unfitted(2)
    with torch.no_grad():
        lift.fitted[:] = True
        lift.weights[:, 1] = 1.0  # x = y = z = u: the output follows the input
    holder = torch.nn.Module()
    holder.geo_objects = torch.nn.Module()
    holder.geo_objects.lift = lift
    tap, hold = bench.LiftTap(holder), bench.LiftHold(holder)
    first = lift(torch.full((1, 2, 2), 0.1))
    later = lift(torch.full((1, 2, 2), 0.7))
    assert torch.equal(later, first) and first[0, 0, 0].item() == pytest.approx(0.1)
    assert tap.last[0, 0] == pytest.approx(0.7)  # the tap records the live estimate
    hold.reset()
    assert lift(torch.full((1, 2, 2), 0.7))[0, 0, 0].item() == pytest.approx(0.7)


def test_success_is_binned_by_the_grasps_yaw_error_and_open_gripper_episodes_are_left_out(bench):
    def row(yaw, ok):
        return {"success": ok, "grasp": {"xy_err_cm": 1.0, "height_cm": 0.5, "yaw_err_deg": yaw}}

    rows = [row(5.0, True), row(-20.0, True), row(-50.0, False), row(60.0, False), row(35.0, False),
            {"success": False, "grasp": None}]
    s = bench.by_grasp_yaw_error(rows)
    assert s["bins"] == {"0-15deg": {"episodes": 1, "successes": 1, "success": 1.0},
                         "15-30deg": {"episodes": 1, "successes": 1, "success": 1.0},
                         "30-45deg": {"episodes": 1, "successes": 0, "success": 0.0},
                         ">=45deg": {"episodes": 2, "successes": 0, "success": 0.0}}
    assert s["attempts"] == 5 and s["median_abs_yaw_err_deg"] == 35.0
    assert s["median_abs_yaw_err_deg_success"] == 12.5 and s["median_abs_yaw_err_deg_failure"] == 50.0
    assert bench.by_grasp_yaw_error([{"success": True, "grasp": None}]) == {}


def test_attempts_are_sorted_by_which_way_the_wrist_turned(bench):
    def row(need, turned, ok):
        return {"success": ok, "grasp": {"yaw_err_deg": turned - need, "need_turn_deg": need, "turned_deg": turned}}

    rows = [row(60.0, 55.0, True), row(-40.0, -35.0, False), row(60.0, 4.0, False), row(-45.0, -9.9, False),
            row(60.0, -33.0, False), row(-50.0, 30.0, False),
            row(12.0, -40.0, False),  # needed under 20 degrees: left out
            {"success": False, "grasp": None}]
    assert bench.by_turn(rows) == {"min_need_deg": 20.0, "still_deg": 10.0,
                                   "toward": {"episodes": 2, "successes": 1},
                                   "still": {"episodes": 2, "successes": 0},
                                   "away": {"episodes": 2, "successes": 0}}


def test_the_experts_recorded_turn_is_the_turn_it_needed(bench):
    """Run through the benchmark's own episode loop, the scripted expert turns its wrist by
    need_turn_deg (within 3 degrees) before it closes, on seeds that need either direction."""
    from mix3d_core.eval.adapters import ExpertChunkPolicy
    from sim_bridge.config import SimConfig
    from sim_bridge.env import SimEnv
    from sim_bridge.tasks import TASKS

    env = SimEnv(SimConfig(render=False))
    try:
        needs = []
        for seed in (1_030_000, 1_030_002):  # eggplant scenes: -79 and +60 degrees from the home yaw
            r = bench.run_episode(env, ExpertChunkPolicy(env), "eggplant_in_basket", seed,
                                 TASKS["eggplant_in_basket"].source)
            g = r["grasp"]
            assert r["success"] and abs(g["turned_deg"] - g["need_turn_deg"]) < 3.0, g
            needs.append(g["need_turn_deg"])
        assert needs[0] < -45 and needs[1] > 45
    finally:
        env.close()
