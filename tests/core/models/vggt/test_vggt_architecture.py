"""VGGT-1B parity with the official facebook/VGGT-1B checkpoint layout, and the tiny preset."""
from __future__ import annotations


import pytest
import torch

from mix3d_core.models.utils import count_parameters, count_tensors
from mix3d_core.models.vggt import VGGT, VGGTConfig

# Official facebook/VGGT-1B `model.pt`: 1797 tensors, 1,256,537,516 parameters, including a track
# head that mix3d does not build. Its size, derived from the official TrackHead (DPT feature head,
# features=128, + BaseTrackerPredictor: corr_levels=7, radius=4, hidden 384, 6+6 blocks), is:
OFFICIAL_TENSORS, OFFICIAL_PARAMS = 1797, 1_256_537_516
TRACK_HEAD_TENSORS, TRACK_HEAD_PARAMS = 394, 65_941_396
AGGREGATOR_PARAMS = 909_112_320


def _block(prefix: str, d: int, hidden: int, qk_norm_dim: int | None = None) -> dict[str, tuple[int, ...]]:
    keys = {
        "norm1.weight": (d,), "norm1.bias": (d,),
        "attn.qkv.weight": (3 * d, d), "attn.qkv.bias": (3 * d,),
        "attn.proj.weight": (d, d), "attn.proj.bias": (d,),
        "ls1.gamma": (d,), "norm2.weight": (d,), "norm2.bias": (d,),
        "mlp.fc1.weight": (hidden, d), "mlp.fc1.bias": (hidden,),
        "mlp.fc2.weight": (d, hidden), "mlp.fc2.bias": (d,), "ls2.gamma": (d,),
    }
    if qk_norm_dim:
        for n in ("q_norm", "k_norm"):
            keys[f"attn.{n}.weight"] = (qk_norm_dim,)
            keys[f"attn.{n}.bias"] = (qk_norm_dim,)
    return {f"{prefix}.{k}": v for k, v in keys.items()}


def _dpt(prefix: str, out_dim: int) -> dict[str, tuple[int, ...]]:
    oc, f, d = (256, 512, 1024, 1024), 256, 2048
    keys: dict[str, tuple[int, ...]] = {"norm.weight": (d,), "norm.bias": (d,)}
    for i, c in enumerate(oc):
        keys[f"projects.{i}.weight"] = (c, d, 1, 1)
        keys[f"projects.{i}.bias"] = (c,)
        keys[f"scratch.layer{i + 1}_rn.weight"] = (f, c, 3, 3)
    for i, k in ((0, 4), (1, 2)):  # ConvTranspose2d weights are [in, out, k, k]
        keys[f"resize_layers.{i}.weight"] = (oc[i], oc[i], k, k)
        keys[f"resize_layers.{i}.bias"] = (oc[i],)
    keys["resize_layers.3.weight"] = (1024, 1024, 3, 3)
    keys["resize_layers.3.bias"] = (1024,)
    for r in (1, 2, 3, 4):
        keys[f"scratch.refinenet{r}.out_conv.weight"] = (f, f, 1, 1)
        keys[f"scratch.refinenet{r}.out_conv.bias"] = (f,)
        for unit in ((1, 2) if r < 4 else (2,)):
            for conv in (1, 2):
                keys[f"scratch.refinenet{r}.resConfUnit{unit}.conv{conv}.weight"] = (f, f, 3, 3)
                keys[f"scratch.refinenet{r}.resConfUnit{unit}.conv{conv}.bias"] = (f,)
    keys.update({
        "scratch.output_conv1.weight": (128, 256, 3, 3), "scratch.output_conv1.bias": (128,),
        "scratch.output_conv2.0.weight": (32, 128, 3, 3), "scratch.output_conv2.0.bias": (32,),
        "scratch.output_conv2.2.weight": (out_dim, 32, 1, 1), "scratch.output_conv2.2.bias": (out_dim,),
    })
    return {f"{prefix}.{k}": v for k, v in keys.items()}


def official_vggt1b_layout() -> dict[str, tuple[int, ...]]:
    """Names and shapes of facebook/VGGT-1B minus track_head.*, written from the official sources."""
    c = 1024
    spec: dict[str, tuple[int, ...]] = {
        "aggregator.camera_token": (1, 2, 1, c),
        "aggregator.register_token": (1, 2, 4, c),
        "aggregator.patch_embed.cls_token": (1, 1, c),
        "aggregator.patch_embed.pos_embed": (1, 1 + 37 * 37, c),
        "aggregator.patch_embed.register_tokens": (1, 4, c),
        "aggregator.patch_embed.mask_token": (1, c),
        "aggregator.patch_embed.patch_embed.proj.weight": (c, 3, 14, 14),
        "aggregator.patch_embed.patch_embed.proj.bias": (c,),
        "aggregator.patch_embed.norm.weight": (c,),
        "aggregator.patch_embed.norm.bias": (c,),
    }
    for i in range(24):
        spec.update(_block(f"aggregator.patch_embed.blocks.{i}", c, 4 * c))
        spec.update(_block(f"aggregator.frame_blocks.{i}", c, 4 * c, qk_norm_dim=64))
        spec.update(_block(f"aggregator.global_blocks.{i}", c, 4 * c, qk_norm_dim=64))
    d = 2 * c
    for i in range(4):
        spec.update(_block(f"camera_head.trunk.{i}", d, 4 * d))
    spec.update({
        "camera_head.token_norm.weight": (d,), "camera_head.token_norm.bias": (d,),
        "camera_head.trunk_norm.weight": (d,), "camera_head.trunk_norm.bias": (d,),
        "camera_head.empty_pose_tokens": (1, 1, 9),
        "camera_head.embed_pose.weight": (d, 9), "camera_head.embed_pose.bias": (d,),
        "camera_head.poseLN_modulation.1.weight": (3 * d, d), "camera_head.poseLN_modulation.1.bias": (3 * d,),
        "camera_head.pose_branch.fc1.weight": (d // 2, d), "camera_head.pose_branch.fc1.bias": (d // 2,),
        "camera_head.pose_branch.fc2.weight": (9, d // 2), "camera_head.pose_branch.fc2.bias": (9,),
    })
    spec.update(_dpt("depth_head", 2))
    spec.update(_dpt("point_head", 4))
    return spec


@pytest.fixture(scope="module")
def meta_vggt() -> VGGT:
    with torch.device("meta"):
        return VGGT()


def test_full_vggt_matches_official_layout(meta_vggt: VGGT) -> None:
    got = {k: tuple(v.shape) for k, v in meta_vggt.state_dict().items()}
    want = official_vggt1b_layout()
    assert sorted(set(got) - set(want)) == []
    assert sorted(set(want) - set(got)) == []
    assert {k: v for k, v in got.items() if want[k] != v} == {}


def test_full_vggt_parameter_and_tensor_counts(meta_vggt: VGGT) -> None:
    assert count_parameters(meta_vggt.aggregator) == AGGREGATOR_PARAMS
    total = count_parameters(meta_vggt)
    assert total == 1_190_596_120
    assert total + TRACK_HEAD_PARAMS == OFFICIAL_PARAMS
    assert count_tensors(meta_vggt) + TRACK_HEAD_TENSORS == OFFICIAL_TENSORS
    # every state tensor is a parameter (the normalisation constants are non-persistent buffers)
    assert count_tensors(meta_vggt) == len(list(meta_vggt.parameters()))
    assert count_parameters(meta_vggt, trainable_only=True) == total - 1024  # frozen DINOv2 mask_token


def test_count_parameters_rejects_non_modules() -> None:
    with pytest.raises(TypeError, match="nn.Module"):
        count_parameters(torch.zeros(3))  # type: ignore[arg-type]


def test_tiny_preset_size_and_outputs(tiny_vggt: VGGT) -> None:
    n = count_parameters(tiny_vggt)
    assert 1_000_000 <= n <= 3_000_000
    x = torch.rand(1, 2, 3, 112, 112)
    # speed is measured in benchmarks/vggt_geometry.py, not asserted here
    with torch.no_grad():
        out = tiny_vggt(x)
    assert out["pose_enc"].shape == (1, 2, 9)
    assert len(out["pose_enc_list"]) == 4
    assert out["depth"].shape == (1, 2, 112, 112, 1)
    assert out["depth_conf"].shape == (1, 2, 112, 112)
    assert out["world_points"].shape == (1, 2, 112, 112, 3)
    assert out["world_points_conf"].shape == (1, 2, 112, 112)
    assert (out["depth"] > 0).all() and (out["depth_conf"] > 1).all()  # exp / 1+exp activations
    assert (out["pose_enc"][..., 7:] >= 0).all()  # relu field of view


def test_tiny_heads_receive_gradients(tiny_vggt: VGGT) -> None:
    x = torch.rand(1, 2, 3, 112, 112)
    out = tiny_vggt(x)
    loss = out["depth"].mean() + out["world_points"].abs().mean() + out["pose_enc"].pow(2).mean()
    loss.backward()
    for head in (tiny_vggt.camera_head, tiny_vggt.depth_head, tiny_vggt.point_head):
        grads = [p.grad for p in head.parameters() if p.requires_grad]
        assert any(g is not None and g.abs().sum() > 0 for g in grads)
    tiny_vggt.zero_grad(set_to_none=True)


def test_unbatched_input_and_disabled_heads() -> None:
    cfg = VGGTConfig.from_dict({"enable_point": False, "enable_camera": False}, base=VGGTConfig.tiny())
    model = VGGT(cfg).eval()
    assert model.point_head is None and model.camera_head is None
    with torch.no_grad():
        out = model(torch.rand(2, 3, 112, 112))
    assert set(out) == {"depth", "depth_conf"}
    assert out["depth"].shape == (1, 2, 112, 112, 1)


@pytest.mark.parametrize(
    "overrides, match",
    [
        ({"img_size": 113}, "multiple of patch_size"),
        ({"embed_dim": 62}, "divisible by num_heads"),
        ({"num_heads": 32}, "divisible by 4"),
        ({"patch_embed": "resnet"}, "patch_embed"),
        ({"patch_embed": "dinov2_vits14_reg"}, "does not match"),
        ({"aa_order": ("frame",)}, "aa_order"),
        ({"dpt_intermediate_layer_idx": (0, 1, 2, 3)}, "dpt_intermediate_layer_idx"),
        ({"depth": 0}, "depth"),
    ],
)
def test_config_validation(overrides: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        VGGTConfig.from_dict(overrides, base=VGGTConfig.tiny())


def test_config_dict_roundtrip_and_unknown_keys() -> None:
    cfg = VGGTConfig.tiny()
    assert VGGTConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        VGGTConfig.from_dict({"bogus": 1})
    assert VGGTConfig.full() == VGGTConfig()
