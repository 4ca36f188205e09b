"""Prompt building, torch pixel path vs the image processor, token insertion."""
from __future__ import annotations

import torch

from mix3d_core.models.mllm import insert_tokens


def test_pixel_values_equal_the_image_processor(tiny_qwen3, views):
    flat = views.flatten(0, 1)  # [B*V, 3, H, W]
    ours, grid = tiny_qwen3.prompts.pixel_values(flat)
    kw = dict(do_rescale=False, do_convert_rgb=False, return_tensors="pt")
    ref = tiny_qwen3.image_processor(images=[im.numpy() for im in flat], do_resize=False, **kw)
    assert torch.equal(grid, ref["image_grid_thw"])
    torch.testing.assert_close(ours, ref["pixel_values"], atol=1e-6, rtol=0)
    # with resizing on, the PIL backend quantises floats to uint8 even at the same size: the
    # torch path avoids that round trip, so the two differ by at most one grey level
    lossy = tiny_qwen3.image_processor(images=[im.numpy() for im in flat], **kw)["pixel_values"]
    step = 1 / 255 / min(tiny_qwen3.image_processor.image_std)
    assert (ours - lossy).abs().max() <= step + 1e-6


def test_views_are_resized_to_the_processor_grid(tiny_qwen3):
    # 100x150 -> smart_resize to multiples of 32 px within the pixel limits
    pv, grid = tiny_qwen3.prompts.pixel_values(torch.rand(3, 3, 100, 150))
    th, tw = tiny_qwen3.prompts.target_size(100, 150)
    assert th % 32 == 0 and tw % 32 == 0
    assert grid.tolist() == [[1, th // 16, tw // 16]] * 3
    assert pv.shape == (3 * (th // 16) * (tw // 16), 3 * 2 * 16 * 16)


def test_prompt_is_the_chat_template(tiny_qwen3):
    ids, pos = tiny_qwen3.prompts.prompt("open the drawer", 2, (1, 8, 8))
    text = tiny_qwen3.tokenizer.decode(ids)
    assert text.startswith("<|im_start|>user\n<|vision_start|><|image_pad|>")
    assert text.count("<|image_pad|>") == 32 and text.count("<|vision_end|>") == 2
    assert text.endswith("open the drawer<|im_end|>\n<|im_start|>assistant\n")
    assert pos.shape == (3, len(ids))
    # M-RoPE: a visual block spans a 4x4 (h, w) grid at one temporal position
    vis = ids == tiny_qwen3.image_token_id
    first = pos[:, vis][:, :16]
    assert first[0].unique().numel() == 1 and first[1].unique().numel() == 4 and first[2].unique().numel() == 4


def test_any_unicode_instruction_encodes(tiny_qwen3, views):
    with torch.no_grad():
        out = tiny_qwen3.encode(views, ["Lege den Würfel 🧊 in die Schüssel", "x"])
    assert torch.isfinite(out.hidden).all()


def _embedded(enc, views, instructions):
    return enc.embed(enc.prepare(views, instructions))


def test_insert_at_end_keeps_earlier_states(tiny_qwen3, views):
    ins = ["pick up the cube", "put the red block into the blue bowl"]
    with torch.no_grad():
        inp = _embedded(tiny_qwen3, views, ins)
        base = tiny_qwen3.run_decoder(inp)
        extra = torch.randn(2, 3, 128)
        new, index = insert_tokens(inp, extra, "end")
        out = tiny_qwen3.run_decoder(new)
    lengths = inp.mask.sum(1)
    assert index.tolist() == [[int(n) + k for k in range(3)] for n in lengths]
    assert new.mask.sum(1).tolist() == (lengths + 3).tolist()
    assert torch.equal(new.visual_mask.sum(1), inp.visual_mask.sum(1))
    for b in range(2):
        n = int(lengths[b])
        # causal attention: tokens before the inserted ones are unchanged
        torch.testing.assert_close(out.hidden[b, :n], base.hidden[b, :n], atol=1e-5, rtol=1e-5)
        assert torch.equal(new.embeds[b, n:n + 3], extra[b])
        last = int(inp.position_ids[:, b, :n].max())
        assert new.position_ids[:, b, n:n + 3].tolist() == [[last + 1, last + 2, last + 3]] * 3
        assert new.inserted_mask[b].sum() == 3


def test_insert_at_start_shifts_positions(tiny_qwen3, views):
    with torch.no_grad():
        inp = _embedded(tiny_qwen3, views, ["pick up the cube", "open the drawer now"])
        new, index = insert_tokens(inp, torch.zeros(2, 2, 128), "start")
    assert index.tolist() == [[0, 1], [0, 1]]
    assert new.position_ids[:, :, :2].tolist() == [[[0, 1], [0, 1]]] * 3
    real = inp.mask
    assert torch.equal(new.position_ids[:, :, 2:][:, real], inp.position_ids[:, real] + 2)
    assert torch.equal(new.visual_mask[:, 2:], inp.visual_mask)
    assert torch.equal(new.embeds[:, 2:], inp.embeds)
