import math

import pytest

from mix3d_core.eval.stats import two_proportion_z, wilson_interval


def test_wilson_known_values():
    # 5/10 -> (0.2366, 0.7634) (standard tables)
    lo, hi = wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-3) and hi == pytest.approx(0.7634, abs=1e-3)
    # the interval at 0 successes is not degenerate (Wald would give [0, 0])
    lo, hi = wilson_interval(0, 50)
    assert lo == 0.0 and 0.05 < hi < 0.09


def test_wilson_contains_rate_and_shrinks():
    for k, n in [(1, 4), (30, 50), (49, 50)]:
        lo, hi = wilson_interval(k, n)
        assert lo <= k / n <= hi
    assert (wilson_interval(50, 100)[1] - wilson_interval(50, 100)[0]) < (
        wilson_interval(5, 10)[1] - wilson_interval(5, 10)[0])
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_two_proportion_z_sign():
    assert two_proportion_z(40, 50, 20, 50) > 3
    assert two_proportion_z(20, 50, 20, 50) == 0
    assert math.isfinite(two_proportion_z(0, 10, 0, 10))
