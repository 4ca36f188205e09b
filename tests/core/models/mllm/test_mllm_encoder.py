"""MLLMEncoder over a tiny Qwen3-VL: loading, masks, layers, gradients, reference forward."""
from __future__ import annotations

import json

import pytest
import torch

from mix3d_core.models.mllm import CONFIG_NAME, MLLMConfig, MLLMEncoder

SHORT, LONG = "pick up the cube", "put the red block into the blue bowl next to the plate"


def test_saved_model_loads_with_identical_hidden_states(tiny_qwen3, saved_qwen3, views):
    assert (saved_qwen3 / "model.safetensors").is_file()
    loaded = MLLMEncoder.from_pretrained(saved_qwen3)
    assert loaded.arch == "qwen3_vl" and loaded.hidden_size == 128 and loaded.num_hidden_layers == 2
    with torch.no_grad():
        a = tiny_qwen3.encode(views, [SHORT, LONG])
        b = loaded.encode(views, [SHORT, LONG])
    assert torch.equal(a.mask, b.mask) and torch.equal(a.visual_mask, b.visual_mask)
    assert torch.equal(a.hidden, b.hidden)


def test_loads_a_directory_without_mix3d_config(saved_qwen3, tmp_path, views):
    # a real Hugging Face checkpoint has no mix3d_mllm.json: defaults must do
    plain = tmp_path / "plain"
    plain.mkdir()
    for f in saved_qwen3.iterdir():
        if f.name != CONFIG_NAME:
            (plain / f.name).write_bytes(f.read_bytes())
    enc = MLLMEncoder.from_pretrained(plain, config=MLLMConfig.tiny(model_dir=str(plain)))
    with torch.no_grad():
        assert enc.encode(views, [SHORT, LONG]).hidden.shape[-1] == 128


def test_missing_directory_error_names_it(tmp_path):
    missing = tmp_path / "no_such_qwen"
    with pytest.raises(FileNotFoundError, match="no_such_qwen"):
        MLLMEncoder.from_pretrained(missing)
    with pytest.raises(FileNotFoundError, match="no_such_qwen"):
        MLLMEncoder.from_config(MLLMConfig.full(model_dir=str(missing)))


def test_hidden_size_mismatch_is_an_error(saved_qwen3):
    with pytest.raises(ValueError, match="hidden_size 128"):
        MLLMEncoder.from_pretrained(saved_qwen3, config=MLLMConfig.tiny(model_dir=str(saved_qwen3), hidden_size=64,
                                                                        intermediate_size=128, num_attention_heads=2,
                                                                        num_key_value_heads=1))


def test_masks_with_padding(tiny_qwen3, views):
    with torch.no_grad():
        out = tiny_qwen3.encode(views, [SHORT, LONG])
    n_short = len(tiny_qwen3.prompts.prompt(SHORT, 2, (1, 8, 8))[0])
    n_long = len(tiny_qwen3.prompts.prompt(LONG, 2, (1, 8, 8))[0])
    assert n_short < n_long
    assert out.hidden.shape == (2, n_long, 128)
    assert out.mask.dtype == torch.bool and out.mask.sum(1).tolist() == [n_short, n_long]
    # right padding: real tokens first
    assert out.mask[0, :n_short].all() and not out.mask[0, n_short:].any()
    # two 128x128 views -> 2 x 16 visual tokens, all real, inside the user turn
    assert out.visual_mask.sum(1).tolist() == [32, 32] and out.visual_grid == (4, 4)
    assert not (out.visual_mask & ~out.mask).any()
    ids = tiny_qwen3.prepare(views, [SHORT, LONG]).input_ids
    assert (ids[out.visual_mask] == tiny_qwen3.image_token_id).all()
    assert not out.inserted_mask.any()


def test_sample_states_do_not_depend_on_batch_padding(tiny_qwen3, views):
    with torch.no_grad():
        both = tiny_qwen3.encode(views, [SHORT, LONG])
        alone = tiny_qwen3.encode(views[:1], [SHORT])
    n = int(alone.mask.sum())
    torch.testing.assert_close(both.hidden[0, :n], alone.hidden[0], atol=1e-5, rtol=1e-5)


def test_equals_the_transformers_model_forward(tiny_qwen3, views):
    batch = tiny_qwen3.prepare(views, [SHORT, LONG])
    with torch.no_grad():
        ref = tiny_qwen3.model.model(
            input_ids=batch.input_ids, attention_mask=batch.attention_mask.long(),
            pixel_values=batch.pixel_values, image_grid_thw=batch.image_grid_thw,
            mm_token_type_ids=batch.mm_token_type_ids).last_hidden_state
        out = tiny_qwen3.encode(views, [SHORT, LONG])
    m = out.mask
    torch.testing.assert_close(out.hidden[m], ref[m], atol=1e-5, rtol=1e-5)


def test_num_layers_returns_distinct_last_layers(tiny_qwen3, views):
    with torch.no_grad():
        one = tiny_qwen3.encode(views, [SHORT, LONG], num_layers=1)
        two = tiny_qwen3.encode(views, [SHORT, LONG], num_layers=2)
    assert len(one.layers) == 1 and one.layers[0] is one.hidden
    assert len(two.layers) == 2 and two.layers[-1] is two.hidden
    assert all(t.shape == two.hidden.shape for t in two.layers)
    assert not torch.allclose(two.layers[0], two.layers[1])
    torch.testing.assert_close(one.hidden, two.hidden)
    with pytest.raises(ValueError, match="num_layers"):
        tiny_qwen3.encode(views, [SHORT, LONG], num_layers=3)


def test_gradients_reach_llm_and_vision_params(views):
    enc = MLLMEncoder.from_config(MLLMConfig.tiny(seed=1)).train()
    out = enc.encode(views, [SHORT, LONG], num_layers=2)
    loss = sum((t[out.mask] ** 2).mean() for t in out.layers)
    loss.backward()
    for name, p in [("embed", enc.input_embeddings.weight),
                    ("decoder0", enc.decoder_layers[0].self_attn.q_proj.weight),
                    ("vision", enc.vision_encoder.patch_embed.proj.weight)]:
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_input_hook_runs_and_is_removed(tiny_qwen3, views):
    seen = []
    handle = tiny_qwen3.register_input_hook(lambda inp: seen.append(inp.embeds.shape) or None)
    with torch.no_grad():
        tiny_qwen3.encode(views, [SHORT, LONG])
        handle.remove()
        tiny_qwen3.encode(views, [SHORT, LONG])
    assert len(seen) == 1 and seen[0][0] == 2


def test_bad_inputs_are_named(tiny_qwen3, views):
    with pytest.raises(ValueError, match="images must be"):
        tiny_qwen3.encode(views[0], [SHORT])
    with pytest.raises(ValueError, match="instructions"):
        tiny_qwen3.encode(views, [SHORT])
    with pytest.raises(ValueError, match="float"):
        tiny_qwen3.encode((views * 255).to(torch.uint8), [SHORT, LONG])


def test_config_presets_and_validation(saved_qwen3):
    full = MLLMConfig.full()
    assert full.hidden_size == 2560 and full.model_dir and full.arch == "qwen3_vl"
    assert MLLMConfig.tiny().token_pixels == 32
    with pytest.raises(ValueError, match="mrope_section"):
        MLLMConfig(mrope_section=(4, 4, 4))
    with pytest.raises(ValueError, match="arch"):
        MLLMConfig(arch="llava")
    saved = json.loads((saved_qwen3 / CONFIG_NAME).read_text())
    assert MLLMConfig.from_dict(saved) == MLLMConfig.tiny()
