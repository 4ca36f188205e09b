"""`mid_layer`: H + alpha * CrossAttn(LN(H), F_geo, F_geo) at decoder layer k via a forward hook."""
from __future__ import annotations

import pytest
import torch
from mllm_scheme_checks import (INSTRUCTIONS, check_detach_restores,  # noqa: F401
                                check_one_step_trains_every_param, geo, images, make, mllm, run)


def test_hook_adds_scaled_cross_attention(mllm, images, geo):
    s = make("mid_layer", layer_index=0)
    assert s.alpha.item() == pytest.approx(1e-2)
    with torch.no_grad():
        base = mllm.encode(images, INSTRUCTIONS)
        s.attach(mllm)
        assert s.hooked_layer == 0
        out, cond = run(s, mllm, images, geo)
        assert out.hidden.shape == base.hidden.shape and cond.tokens[0].shape == base.hidden.shape
        assert not torch.allclose(out.hidden, base.hidden)
        s.alpha.zero_()  # alpha = 0: the hook is the identity
        out0, _ = run(s, mllm, images, geo)
        s.detach()
    torch.testing.assert_close(out0.hidden, base.hidden)


def test_default_layer_is_middle_and_range_checked(mllm):
    s = make("mid_layer")
    s.attach(mllm)
    assert s.hooked_layer == (mllm.num_hidden_layers - 1) // 2
    s.detach()
    with pytest.raises(ValueError, match="layer_index 5"):
        make("mid_layer", layer_index=5).attach(mllm)


def test_detach_restores_mllm(mllm, images, geo):
    check_detach_restores(make("mid_layer"), mllm, images, geo, changes_hidden=True)


def test_one_step_trains(mllm, images, geo):
    check_one_step_trains_every_param(make("mid_layer"), mllm, images, geo)
