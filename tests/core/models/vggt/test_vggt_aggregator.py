"""Aggregator behaviour: shapes, special tokens, normalisation inside, layer selection, DINOv2 embed."""
from __future__ import annotations

import pytest
import torch

from mix3d_core.models.vggt import IMAGENET_MEAN, IMAGENET_STD, VGGT, Aggregator
from mix3d_core.models.vggt.aggregator import first_vs_rest
from mix3d_core.models.vggt.dinov2 import DinoVisionTransformer


def test_output_shapes_and_patch_start(tiny_vggt: VGGT) -> None:
    agg = tiny_vggt.aggregator
    x = torch.rand(2, 3, 3, 112, 112)
    with torch.no_grad():
        layers, start = agg(x)
    assert start == 1 + 4 == agg.patch_start_idx
    assert len(layers) == agg.depth == 2
    for t in layers:
        assert t.shape == (2, 3, start + 8 * 8, 2 * 64)


def test_non_square_images_keep_patch_grid(tiny_vggt: VGGT) -> None:
    with torch.no_grad():
        layers, start = tiny_vggt.aggregator(torch.rand(1, 2, 3, 56, 98))
    assert layers[-1].shape == (1, 2, start + 4 * 7, 128)


def test_first_frame_gets_its_own_special_tokens(tiny_vggt: VGGT) -> None:
    agg = tiny_vggt.aggregator
    tokens, pos = agg.embed(torch.rand(2, 3, 3, 112, 112))
    tokens = tokens.view(2, 3, *tokens.shape[1:])  # [B, S, P, C]
    r = agg.num_register_tokens
    for b in range(2):
        assert torch.equal(tokens[b, 0, 0], agg.camera_token[0, 0, 0])
        assert torch.equal(tokens[b, 0, 1 : 1 + r], agg.register_token[0, 0])
        for s in (1, 2):
            assert torch.equal(tokens[b, s, 0], agg.camera_token[0, 1, 0])
            assert torch.equal(tokens[b, s, 1 : 1 + r], agg.register_token[0, 1])
    assert not torch.allclose(agg.camera_token[0, 0], agg.camera_token[0, 1])
    # special tokens carry position 0, patches start at (1, 1)
    assert pos is not None and (pos[:, : 1 + r] == 0).all() and pos[:, 1 + r :].min() == 1


def test_identical_views_differ_only_for_the_first_frame(tiny_vggt: VGGT) -> None:
    img = torch.rand(1, 1, 3, 112, 112)
    with torch.no_grad():
        last = tiny_vggt.aggregator(img.expand(1, 3, -1, -1, -1).contiguous())[0][-1]
    assert torch.allclose(last[:, 1], last[:, 2], atol=1e-5)
    assert (last[:, 0] - last[:, 1]).abs().max() > 1e-3


def test_first_vs_rest_layout() -> None:
    tok = torch.arange(2.0).view(1, 2, 1, 1)
    out = first_vs_rest(tok, 2, 3).view(2, 3)
    assert out.tolist() == [[0, 1, 1], [0, 1, 1]]


def test_imagenet_normalisation_happens_inside(tiny_vggt: VGGT) -> None:
    agg = tiny_vggt.aggregator
    seen: list[torch.Tensor] = []
    handle = agg.patch_embed.register_forward_pre_hook(lambda _m, args: seen.append(args[0].detach().clone()))
    try:
        x = torch.rand(1, 2, 3, 112, 112)
        with torch.no_grad():
            agg(x)
    finally:
        handle.remove()
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    assert torch.allclose(seen[0], (x.view(2, 3, 112, 112) - mean) / std, atol=1e-6)


def test_layer_selection_matches_full_output(tiny_vggt: VGGT) -> None:
    x = torch.rand(1, 2, 3, 112, 112)
    with torch.no_grad():
        full, _ = tiny_vggt.aggregator(x)
        picked, _ = tiny_vggt.aggregator(x, layers=[-1, 0])
    assert torch.equal(picked[0], full[-1]) and torch.equal(picked[1], full[0])
    with pytest.raises(IndexError, match="out of range"):
        tiny_vggt.aggregator(x, layers=[2])


def test_global_order_and_block_size_variants() -> None:
    torch.manual_seed(0)
    agg = Aggregator(img_size=56, embed_dim=32, depth=4, num_heads=2, patch_embed="conv",
                     aa_order=("global", "frame"), aa_block_size=2).eval()
    with torch.no_grad():
        layers, start = agg(torch.rand(1, 2, 3, 56, 56))
    assert len(layers) == 4 and layers[0].shape == (1, 2, start + 16, 64)


def test_gradient_checkpointing_gives_same_gradients(tiny_vggt: VGGT) -> None:
    agg = tiny_vggt.aggregator
    x = torch.rand(1, 2, 3, 112, 112)
    grads = []
    for ckpt in (False, True):
        agg.use_checkpoint = ckpt
        agg.zero_grad(set_to_none=True)
        agg(x)[0][-1].square().mean().backward()
        grads.append(agg.frame_blocks[0].attn.qkv.weight.grad.clone())
    agg.use_checkpoint = False
    agg.zero_grad(set_to_none=True)
    assert torch.allclose(grads[0], grads[1], atol=1e-6)


@pytest.mark.parametrize(
    "images, match",
    [(torch.rand(2, 3, 112, 112), r"\[B, S, 3, H, W\]"), (torch.rand(1, 2, 4, 112, 112), "3 input channels"),
     (torch.rand(1, 2, 3, 100, 112), "multiple of patch_size")],
)
def test_bad_inputs_raise(tiny_vggt: VGGT, images: torch.Tensor, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        tiny_vggt.aggregator(images)


def test_constructor_validation() -> None:
    with pytest.raises(ValueError, match="embed_dim"):
        Aggregator(patch_embed="dinov2_vits14_reg", embed_dim=64, depth=1, num_heads=4)
    with pytest.raises(ValueError, match="aa_block_size"):
        Aggregator(patch_embed="conv", img_size=28, embed_dim=32, depth=3, num_heads=2, aa_block_size=2)


def test_dinov2_patch_embed_variants_build_with_official_shapes() -> None:
    with torch.device("meta"):
        for name, dim, depth in (("dinov2_vits14_reg", 384, 12), ("dinov2_vitb14_reg", 768, 12)):
            agg = Aggregator(patch_embed=name, embed_dim=dim, depth=1, num_heads=dim // 64)
            sd = agg.state_dict()
            assert sd["patch_embed.pos_embed"].shape == (1, 1 + 37 * 37, dim)
            assert sd["patch_embed.register_tokens"].shape == (1, 4, dim)
            assert f"patch_embed.blocks.{depth - 1}.ls2.gamma" in sd
            assert f"patch_embed.blocks.{depth}.ls2.gamma" not in sd


def test_dino_position_embedding_resamples_to_any_grid() -> None:
    torch.manual_seed(0)
    vit = DinoVisionTransformer(img_size=56, patch_size=14, embed_dim=32, depth=1, num_heads=2,
                                num_register_tokens=2).eval()
    with torch.no_grad():
        same = vit.forward_features(torch.rand(1, 3, 56, 56))
        wide = vit(torch.rand(2, 3, 42, 70))
    assert same["x_norm_patchtokens"].shape == (1, 16, 32)
    assert same["x_norm_regtokens"].shape == (1, 2, 32)
    assert wide.shape == (2, 3 * 5, 32)
    # at the native grid the learned table is used as is
    assert vit.interpolate_pos_encoding(17, 56, 56) is vit.pos_embed
