"""benchmarks/bench_eval_ros.py: the graph runs with the in-process run's executed steps and flow
sampling, and the comparison counts successes on the matched seeds."""
from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_eval_ros")


def test_the_graph_gets_the_inprocess_runs_settings(bench):
    inproc = {"execution": {"mode": "open_loop", "execute_steps": 4, "ensemble_decay": 0.1},
              "sampling": {"num_steps": 4, "noise_scale": 0.0}}
    assert bench.same_settings(inproc) == ["--execute-steps", "4", "--num-steps", "4", "--noise-scale", "0.0"]
    # a report that recorded no k (the executor's T // 2) or no sampling adds nothing for it
    assert bench.same_settings({"execution": {"execute_steps": None}}) == []


def test_comparison_counts_matched_seeds_and_refuses_missing_ones(bench):
    inproc = [{"task": "a", "seed": s, "success": s % 2 == 0} for s in range(8)]
    ros = [{"task": "a", "seed": s, "success": s in (0, 2, 3)} for s in range(4)]
    out = bench.compare(ros, inproc)
    assert (out["ros"]["successes"], out["inprocess_same_seeds"]["successes"]) == (3, 2)
    assert out["inprocess_all"]["episodes"] == 8 and out["per_seed_agreement"] == 0.75
    with pytest.raises(SystemExit, match="no result for 1 ROS seeds"):
        bench.compare([{"task": "b", "seed": 0, "success": True}], inproc)
