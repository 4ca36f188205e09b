"""benchmarks/bench_feature_ceiling.py: the lifted object features are the readout's maps applied
to each object's soft-argmax."""
from __future__ import annotations

import numpy as np
import pytest


def test_lifted_xy_applies_each_objects_map_source_role_first(load_benchmark):
    bench = load_benchmark("bench_feature_ceiling")
    w_src0 = np.zeros((6, 2))
    w_src0[1, 0], w_src0[2, 1] = 1.0, 1.0  # object 0 as source: (x, y) = (u, v)
    w_tgt0 = np.full((6, 2), 9.0)  # object 0 as target: never used (it has a source map)
    w_tgt1 = np.zeros((6, 2))
    w_tgt1[0] = [0.5, -0.5]  # object 1 only as target: a constant
    uv = np.array([[[0.2, 0.3], [0.7, 0.1]]])  # [n=1, O=2, 2]
    xy = bench.lifted_xy({(0, 0): w_src0, (1, 0): w_tgt0, (1, 1): w_tgt1}, uv)
    assert xy.shape == (1, 4)
    np.testing.assert_allclose(xy[0], [0.2, 0.3, 0.5, -0.5], atol=1e-6)
    with pytest.raises(KeyError):
        bench.lifted_xy({(0, 0): w_src0}, uv)
