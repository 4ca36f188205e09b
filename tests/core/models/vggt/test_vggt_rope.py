"""2D RoPE: q·k depends only on the relative (dy, dx) offset; rotation keeps norms."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.vggt import RotaryPositionEmbedding2D


def _score(rope: RotaryPositionEmbedding2D, q: torch.Tensor, k: torch.Tensor, pq, pk) -> torch.Tensor:
    pos_q = torch.tensor([[pq]])  # [1, 1, 2]
    pos_k = torch.tensor([[pk]])
    return (rope(q, pos_q) * rope(k, pos_k)).sum()


@pytest.mark.parametrize("head_dim", [16, 64])
def test_relative_position_invariance(head_dim: int) -> None:
    g = torch.Generator().manual_seed(0)
    rope = RotaryPositionEmbedding2D(frequency=100.0)
    q = torch.randn(1, 1, 1, head_dim, generator=g, dtype=torch.float64)
    k = torch.randn(1, 1, 1, head_dim, generator=g, dtype=torch.float64)
    base = _score(rope, q, k, (3, 5), (1, 2))
    for shift in ((1, 0), (0, 4), (7, 9)):
        moved = _score(rope, q, k, (3 + shift[0], 5 + shift[1]), (1 + shift[0], 2 + shift[1]))
        assert torch.allclose(base, moved, atol=1e-10)
    # a different relative offset changes the score, along either axis
    assert not torch.allclose(base, _score(rope, q, k, (4, 5), (1, 2)), atol=1e-6)
    assert not torch.allclose(base, _score(rope, q, k, (3, 6), (1, 2)), atol=1e-6)
    # same position: plain dot product
    assert torch.allclose(_score(rope, q, k, (6, 6), (6, 6)), (q * k).sum(), atol=1e-10)


def test_rotation_preserves_norm_and_shape() -> None:
    rope = RotaryPositionEmbedding2D()
    x = torch.randn(2, 3, 10, 16)
    pos = torch.randint(0, 20, (2, 10, 2))
    y = rope(x, pos)
    assert y.shape == x.shape
    assert torch.allclose(y.norm(dim=-1), x.norm(dim=-1), atol=1e-5)


def test_rope_rejects_bad_shapes() -> None:
    rope = RotaryPositionEmbedding2D()
    with pytest.raises(ValueError, match="divisible by 4"):
        rope(torch.randn(1, 1, 2, 6), torch.zeros(1, 2, 2, dtype=torch.long))
    with pytest.raises(ValueError, match=r"\[B, N, 2\]"):
        rope(torch.randn(1, 1, 2, 8), torch.zeros(1, 2, dtype=torch.long))
