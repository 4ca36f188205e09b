"""benchmarks/bench_open_loop.py: its train/val split is the trainer's, and its scores are the
distances it says they are."""
from __future__ import annotations


import numpy as np
import pytest

from mix3d_core.data import BagDataset, DatasetConfig, synthetic


@pytest.fixture(scope="module")
def bench(load_benchmark):
    return load_benchmark("bench_open_loop")


def test_split_matches_the_trainers_episode_split(tmp_path, bench):
    for i in range(7):
        synthetic.write_episode(tmp_path, f"ep{i}", steps=2, hw=(16, 16))
    train, val = BagDataset(tmp_path, DatasetConfig(image_size=(16, 16), chunk_len=2)).split(0.3, seed=4)
    b_train, b_val = bench.split_bags(str(tmp_path), 0.3, 4)
    assert [e.bag for e in train.episodes] == b_train and [e.bag for e in val.episodes] == b_val
    assert len(b_val) == 2


def test_scores_are_cm_per_step_against_the_mean_action(bench):
    demo = np.zeros((2, 3, 3))
    demo[0, :, 0], demo[1, :, 0] = 0.04, -0.04  # two episodes moving in opposite directions
    planned = demo.copy()
    planned[1, 0, 1] = 0.03  # one first step off by 3 cm
    r = {"planned": planned, "demo": demo, "first": np.array([True, True])}
    mean = demo.mean(0)
    s = bench.score(r, mean, mean)
    assert s["first_step_cm"] == pytest.approx(1.5)  # (0 + 3) / 2
    assert s["first_step_mean_action_cm"] == pytest.approx(4.0)  # the mean (0) misses both by 4 cm
    assert s["chunk_cm"] == pytest.approx(0.5) and s["demo_first_step_cm"] == pytest.approx(4.0)
