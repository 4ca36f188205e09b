import math

import pytest

from mix3d_core.eval.stats import difference_interval, two_proportion_z, two_sided_p, wilson_interval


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


def test_difference_interval_matches_newcombes_worked_example():
    """Newcombe (1998), Stat. Med. 17:873, example (a): 56/70 vs 48/80, method 10 gives
    0.0524 to 0.3339 around the difference 0.2."""
    lo, hi = difference_interval(56, 70, 48, 80)
    assert lo == pytest.approx(0.0524, abs=5e-4) and hi == pytest.approx(0.3339, abs=5e-4)
    lo, hi = difference_interval(0, 50, 0, 50)  # both never succeed: zero difference, a real width
    assert lo < 0 < hi and hi - lo > 0.1


def test_two_sided_p_of_standard_normal_quantiles():
    assert two_sided_p(1.959964) == pytest.approx(0.05, abs=1e-6)
    assert two_sided_p(0.0) == 1.0 and two_sided_p(-3) == two_sided_p(3)
