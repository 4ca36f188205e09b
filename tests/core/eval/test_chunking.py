import numpy as np
import pytest

from mix3d_core.eval.chunking import ChunkExecutor, ExecutionConfig


def _chunk(start, T=8, d=7):
    # action value encodes the absolute step it was planned for
    return np.stack([np.full(d, start + i, dtype=float) for i in range(T)])


def test_open_loop_replans_every_k():
    ex = ChunkExecutor(ExecutionConfig(mode="open_loop", execute_steps=3), horizon=8)
    plans = []
    for step in range(10):
        if ex.needs_plan(step):
            plans.append(step)
            ex.add(step, _chunk(step))
        assert ex.action(step)[0] == step
    assert plans == [0, 3, 6, 9]


def test_default_k_is_half_horizon():
    assert ChunkExecutor(ExecutionConfig(), horizon=8).k == 4
    assert ChunkExecutor(ExecutionConfig(), horizon=1).k == 1


def test_a_checkpoints_k_fills_in_only_when_none_was_given():
    assert ExecutionConfig().with_default_steps(3).execute_steps == 3
    assert ChunkExecutor(ExecutionConfig().with_default_steps(3), horizon=8).k == 3
    assert ExecutionConfig(execute_steps=5).with_default_steps(3).execute_steps == 5  # explicit wins
    assert ExecutionConfig().with_default_steps(None).execute_steps is None              # T // 2 stays
    assert ChunkExecutor(ExecutionConfig().with_default_steps(None), horizon=8).k == 4
    assert ExecutionConfig(mode="ensemble").with_default_steps(3).execute_steps is None  # re-plans every step


def test_ensemble_weights_oldest_most():
    ex = ChunkExecutor(ExecutionConfig(mode="ensemble", ensemble_decay=0.5), horizon=4)
    ex.add(0, np.zeros((4, 1)))
    ex.add(1, np.ones((4, 1)))
    a = ex.action(1)[0]
    w = np.exp(-0.5 * np.arange(2))
    assert a == pytest.approx((w[0] * 0 + w[1] * 1) / w.sum())
    assert ex.needs_plan(2)
    # chunks that no longer cover the step are dropped
    for s in range(2, 6):
        ex.add(s, np.full((4, 1), s))
    assert all(s > 1 for s, _ in ex._chunks)


def test_bad_config_and_chunk():
    with pytest.raises(ValueError):
        ExecutionConfig(mode="bogus")
    ex = ChunkExecutor(ExecutionConfig(), horizon=4)
    with pytest.raises(ValueError):
        ex.add(0, np.zeros(7))
    with pytest.raises(RuntimeError):
        ex.action(0)
