"""The same wrapper loads a tiny Qwen2.5-VL."""
from __future__ import annotations

import torch

from mix3d_core.models.mllm import MLLMConfig, MLLMEncoder


def test_tiny_qwen25_saves_loads_and_encodes(tmp_path, views):
    enc = MLLMEncoder.from_config(MLLMConfig.tiny(arch="qwen2_5_vl"))
    enc.save_pretrained(tmp_path / "q25")
    loaded = MLLMEncoder.from_pretrained(tmp_path / "q25")
    assert loaded.arch == "qwen2_5_vl"
    with torch.no_grad():
        a = enc.encode(views, ["pick up the cube", "open the drawer"], num_layers=2)
        b = loaded.encode(views, ["pick up the cube", "open the drawer"], num_layers=2)
    # 14 px patches: a 128x128 view is resized to 112x112 -> 4x4 merged tokens
    assert a.visual_grid == (4, 4) and a.visual_mask.sum(1).tolist() == [16 * 2] * 2
    assert len(a.layers) == 2 and a.hidden.shape[-1] == 128
    assert torch.equal(a.hidden, b.hidden)
