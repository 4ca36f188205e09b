"""mix3d_core.robot.safety's chunk admission: the length cap and the future-stamp tolerance next
to the existing rules, each counted under its own cause; the limits' validation."""
from __future__ import annotations

import numpy as np
import pytest

from mix3d_core.robot.safety import SAFETY_COUNTERS, SAFETY_PARAMS, SafetyFilter, SafetyLimits


def _chunk(n: int = 16) -> np.ndarray:
    return np.zeros((n, 7))


def test_each_chunk_rule_drops_under_its_own_counter():
    f = SafetyFilter(SafetyLimits(max_chunk_points=16, max_future=0.1, max_age=1.0))
    assert f.admit_chunk(_chunk(16), stamp=10.0, now=10.0) is None  # lockstep: stamp == clock
    assert f.admit_chunk(_chunk(16), stamp=10.1, now=10.0) is None  # at the tolerance
    assert f.admit_chunk(_chunk(17), 10.0, 10.0) == "too_long"
    bad = _chunk(17)
    bad[0, 0] = np.nan
    assert f.admit_chunk(bad, 10.0, 10.0) == "too_long"  # the length goes first
    assert f.admit_chunk(_chunk(), 70.0, 10.0) == "too_new"  # stamped 60 s ahead
    assert f.admit_chunk(_chunk(), 10.11, 10.0) == "too_new"
    assert f.admit_chunk(_chunk(), 8.9, 10.0) == "too_old"
    f.set_estop(True)
    assert f.admit_chunk(_chunk(), 70.0, 10.0) == "estop_drops"
    counts = f.snapshot()
    assert (counts["too_long"], counts["too_new"], counts["too_old"], counts["estop_drops"]) == (2, 2, 1, 1)
    assert set(counts) == set(SAFETY_COUNTERS) and counts["nonfinite"] == 0
    assert f.admit_length(16) is None and f.admit_length(10_000) == "too_long" and f.snapshot()["too_long"] == 3


def test_limits_defaults_and_validation():
    limits = SafetyLimits()
    assert limits.max_chunk_points == SAFETY_PARAMS["max_chunk_points"][0] == 64
    assert limits.max_future == SAFETY_PARAMS["max_future"][0] == 0.1
    assert SafetyLimits.from_params({"max_chunk_points": 32, "max_future": 0.05}).max_chunk_points == 32
    for bad in ({"max_chunk_points": 0}, {"max_chunk_points": 2.5}, {"max_chunk_points": True},
                {"max_future": 0.0}, {"max_future": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            SafetyLimits(**bad)
