"""`early`: projected VGGT tokens appended to the MLLM input sequence."""
from __future__ import annotations

import pytest
import torch
from mllm_scheme_checks import (B, D, INSTRUCTIONS, P, V, check_detach_restores,  # noqa: F401
                                check_one_step_trains_every_param, geo, images, make, mllm, run)


def test_shapes_and_prompt_states_unchanged(mllm, images, geo):
    with torch.no_grad():
        base = mllm.encode(images, INSTRUCTIONS)
        s = make("early")
        s.attach(mllm)
        out, cond = run(s, mllm, images, geo, num_layers=2)
        s.detach()
    n = V * P
    assert out.hidden.shape == (B, base.hidden.shape[1] + n, D) and len(out.layers) == 2
    assert out.mask.sum(1).tolist() == (base.mask.sum(1) + n).tolist()
    assert out.inserted_mask.sum(1).tolist() == [n, n]
    assert torch.equal(out.visual_mask.sum(1), base.visual_mask.sum(1))
    assert cond.tokens[0].shape == out.hidden.shape and torch.equal(cond.mask[0], out.mask)
    for b in range(B):
        k = int(base.mask[b].sum())
        # appended after the prompt: causal attention leaves the prompt's states as they were
        torch.testing.assert_close(out.hidden[b, :k], base.hidden[b, :k], atol=1e-5, rtol=1e-5)
        assert out.inserted_mask[b, k:k + n].all()


def test_detach_restores_mllm(mllm, images, geo):
    check_detach_restores(make("early"), mllm, images, geo, changes_hidden=True)


def test_one_step_trains(mllm, images, geo):
    check_one_step_trains_every_param(make("early"), mllm, images, geo)


def test_needs_geo(mllm):
    s = make("early")
    assert s.needs_vggt_at_inference
    with pytest.raises(ValueError, match="early"):
        s.begin(None)
    with pytest.raises(ValueError, match=r"\[B, V\*P, 32\]"):
        s.begin(torch.randn(B, 4, 7))
