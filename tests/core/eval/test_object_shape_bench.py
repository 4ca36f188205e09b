"""benchmarks/bench_object_shape.py: yaw errors are taken modulo 180 degrees and summarised."""
from __future__ import annotations

import math

import pytest


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_object_shape")


def test_an_axis_and_its_reverse_are_the_same_yaw(bench):
    assert bench.yaw_error_deg(0.1, 0.1 + math.pi) == pytest.approx(0.0, abs=1e-9)
    assert bench.yaw_error_deg(math.radians(80), math.radians(-80)) == pytest.approx(20.0)
    assert bench.yaw_error_deg(0.0, math.radians(90)) == pytest.approx(90.0)
    assert bench.yaw_error_deg(math.radians(10), math.radians(-25)) == pytest.approx(35.0)


def test_the_summary_counts_errors_under_20_degrees(bench):
    s = bench.score([5.0, 15.0, 30.0, 60.0])
    assert s == {"median_deg": 22.5, "mean_deg": 27.5, "within_20deg": 0.5, "n": 4}
