"""Object-centric head of geometry pretraining: per-patch targets, loss, lifting to the table, and
(slow) the head learns: its held-out object centres beat the training-mean position baseline."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from mix3d_core.models.vggt import VGGT, VGGTConfig
from mix3d_core.pretrain.geometry import GeometryPretrainConfig, pretrain_geometry
from mix3d_core.pretrain.geometry_eval import evaluate_objects
from mix3d_core.pretrain.object_targets import (ObjectHead, forward_with_tokens, load_object_head, object_loss,
                                             object_targets, pixel_to_plane_xy, soft_argmax)

SIZE, PATCH, F = 56, 14, 100.0


def _top_down_scene() -> dict[str, np.ndarray]:
    """One 56 px view from 1 m straight above the world origin; object "b" at (0.1, 0.05, 0) covers a
    10x10 pixel square around its projection (37.5, 22.5); object "a" is parked (NaN)."""
    K = np.array([[F, 0, (SIZE - 1) / 2], [0, F, (SIZE - 1) / 2], [0, 0, 1]], np.float32)
    T = np.eye(4, dtype=np.float32)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # OpenCV camera looking down: x = world x, y = -world y
    T[2, 3] = 1.0
    seg = np.zeros((1, 1, SIZE, SIZE), np.uint8)
    seg[0, 0, 18:28, 33:43] = 2
    world = np.array([[[np.nan] * 3, [0.1, 0.05, 0.0]]], np.float32)
    return {"seg": seg, "K": K[None, None], "T_world_cam": T[None, None], "obj_world": world,
            "object_names": np.array(["a", "b"])}


def test_targets_put_the_mask_and_heatmap_peak_on_the_objects_patch():
    t = object_targets(_top_down_scene(), [0], PATCH, sigma=1.0, min_pixels=4)
    assert t["present"].tolist() == [[[False, True]]]
    torch.testing.assert_close(t["centre_px"][0, 0, 1], torch.tensor([37.5, 22.5]))
    heat, frac = t["heat"][0, 0], t["frac"][0, 0]  # [P, O], P = 4x4 row-major
    assert heat[:, 0].abs().max() == 0 and frac[:, 0].abs().max() == 0  # parked: nothing
    assert int(heat[:, 1].argmax()) == 1 * 4 + 2  # row 1 (v 14..27), column 2 (u 28..41)
    assert float(frac[:, 1].sum()) == pytest.approx(100 / PATCH**2)
    assert float(frac[6, 1]) == pytest.approx(10 * 9 / PATCH**2)  # rows 18..27, columns 33..41
    # lifting the centre pixel back to the plane of the object's height gives its world x/y
    xy = pixel_to_plane_xy(t["centre_px"][0, 0, 1], torch.from_numpy(_top_down_scene()["K"][0, 0]),
                           torch.from_numpy(_top_down_scene()["T_world_cam"][0, 0]), torch.tensor(0.0))
    torch.testing.assert_close(xy, torch.tensor([0.1, 0.05]))
    # a hidden object (fewer labelled pixels than min_pixels) is absent
    assert not object_targets(_top_down_scene(), [0], PATCH, min_pixels=101)["present"].any()


def test_loss_prefers_the_target_and_soft_argmax_reads_the_centre():
    t = object_targets(_top_down_scene(), [0], PATCH)
    frac, heat = t["frac"], t["heat"]  # [1, 1, P, O]
    good = object_loss(torch.logit(frac.clamp(1e-4, 1 - 1e-4)), torch.log(heat.clamp(min=1e-12)), t)
    bad = object_loss(torch.zeros_like(frac), torch.zeros_like(heat), t)
    assert good["mask"] < bad["mask"] and good["centre"] < bad["centre"]
    sharp = soft_argmax(50 * heat[:, 0], SIZE, SIZE, PATCH)  # [1, O, 2]
    torch.testing.assert_close(sharp[0, 1], torch.tensor([34.5, 20.5]), atol=0.05, rtol=0)  # the patch centre
    no_objects = {**t, "present": torch.zeros_like(t["present"])}
    assert float(object_loss(frac, heat, no_objects)["centre"]) == 0.0


def test_forward_with_tokens_returns_the_policys_tokens():
    torch.manual_seed(0)
    cfg = VGGTConfig.from_dict({"img_size": 28, "enable_depth": False, "enable_point": False}, base=VGGTConfig.tiny())
    model = VGGT(cfg).eval()
    images = torch.rand(2, 2, 3, 28, 28)
    with torch.no_grad():
        pred, tokens = forward_with_tokens(model, images)
        layers, start = model.aggregator(images, layers=[-1])  # what GeometryEncoder reads
    assert tokens.shape == (2, 2, 4, cfg.feature_dim) and "pose_enc" in pred
    torch.testing.assert_close(tokens, layers[0][:, :, start:])
    assert not model.aggregator._forward_hooks  # the hook is removed again


@pytest.mark.slow
def test_object_head_beats_the_mean_position_baseline_on_heldout_scenes(tmp_path):
    """A tiny fixed scene set (one task, 48 training and 16 held-out scene instants at 112 px):
    trained jointly, the head's held-out object centres must beat each object's training-mean x/y,
    and an untrained model + head, read the same way, must not."""
    torch.set_num_threads(1)
    # the aggregator alone (what the policy reads): the full-resolution DPT heads are most of a
    # step's cost, and the joint run with them is covered in test_geometry_pretrain
    vggt = dataclasses.replace(VGGTConfig.tiny(), img_size=112, enable_camera=False, enable_depth=False,
                               enable_point=False)
    cfg = GeometryPretrainConfig.tiny(vggt=vggt, renders=48, heldout=16, steps=200, batch_size=4,
                                      tasks=("carrot_on_plate",), log_every=20, png_samples=0)
    out = tmp_path / "geo"
    result = pretrain_geometry(cfg, out, progress=False)
    obj = json.loads((out / "metrics.json").read_text())["heldout"]["objects"]
    xy, iou = obj["centre_xy_err_cm"], obj["mask_soft_iou"]
    assert obj["view"] == 0 and xy["model"]["count"] >= 40  # ~4 objects a scene in the primary view
    # 0.75: trained ~0.66 of the baseline here, untrained models (seeds 0..3) 0.87..1.03
    assert xy["model"]["mean"] < 0.75 * xy["train_mean_xy"]["mean"], xy
    assert iou["model"]["mean"] > 1.5 * iou["train_mean_map"]["mean"], iou
    curve = json.loads((out / "metrics.json").read_text())["train"]["loss_curve"]
    assert curve[-1]["object_centre"] < curve[0]["object_centre"]

    head, meta = load_object_head(out)
    assert meta["object_names"] == obj["object_names"] and meta["patch_size"] == 14
    for a, b in zip(head.state_dict().values(), result.object_head.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)

    # the control: the same read-out of an untrained model does not beat the baseline
    heldout = dict(np.load(next(out.glob("renders-heldout-*.npz")), allow_pickle=False))
    train = dict(np.load(next(out.glob("renders-train-*.npz")), allow_pickle=False))
    torch.manual_seed(1)
    fresh = evaluate_objects(VGGT(cfg.vggt_config), ObjectHead(cfg.vggt_config.feature_dim, len(meta["object_names"])),
                             train, heldout, 0, 14, cfg.object_sigma, cfg.object_min_pixels)
    assert fresh["centre_xy_err_cm"]["model"]["mean"] > 0.75 * fresh["centre_xy_err_cm"]["train_mean_xy"]["mean"]
    assert fresh["centre_xy_err_cm"]["model"]["mean"] > xy["model"]["mean"]
