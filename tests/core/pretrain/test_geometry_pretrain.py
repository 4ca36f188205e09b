"""Geometry pretraining of the tiny VGGT: targets, losses, config errors, and a short real run."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from mix3d_core.cli.main import main
from mix3d_core.models.vggt import VGGT, VGGTConfig, load_vggt
from mix3d_core.pretrain import geometry_data
from mix3d_core.pretrain.geometry import GeometryPretrainConfig, fit_lift_for_checkpoint, pretrain_geometry
from mix3d_core.pretrain.geometry_data import _quat_xyzw, camera_targets, make_batch, unproject
from mix3d_core.pretrain.geometry_losses import LossWeights, camera_loss, dense_loss, quat_angle_deg
from mix3d_core.train.optim import warmup_cosine_fraction


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _two_cameras(h: int = 8, w: int = 10):
    K = np.array([[[6.0, 0, (w - 1) / 2], [0, 5.0, (h - 1) / 2], [0, 0, 1]]] * 2)
    T = np.stack([np.eye(4), np.eye(4)])
    T[0, :3, 3] = [1.0, 2.0, 0.5]  # world poses; only the relative pose may matter
    T[1, :3, :3] = _rot_y(0.3)
    T[1, :3, 3] = [1.4, 2.0, 0.5]
    depth = np.full((2, h, w), 2.0, dtype=np.float32)
    depth[1, 0, 0] = 50.0  # beyond max_depth: invalid
    return depth, K, T


def test_camera_targets_follow_vggt_conventions():
    depth, K, T = _two_cameras()
    T_first, pose, scale = camera_targets(depth, K, T, max_depth=10.0)
    np.testing.assert_allclose(T_first[0], np.eye(4), atol=1e-6)
    np.testing.assert_allclose(pose[0, :7], [0, 0, 0, 0, 0, 0, 1], atol=1e-6)  # identity, xyzw
    # camera 1 sits 0.4 m along x of camera 0: extrinsic (cam_1 from cam_0) t = -R^T c
    E1 = np.linalg.inv(T_first[1])
    np.testing.assert_allclose(pose[1, :3] * scale, E1[:3, 3], atol=1e-5)
    assert quat_angle_deg(torch.tensor(pose[1, 3:7]), torch.tensor([0.0, 0, 0, 1])).item() == pytest.approx(
        math.degrees(0.3), abs=1e-3)
    assert pose[1, 3 + 3] >= 0  # real part kept non-negative
    h, w = depth.shape[1:]
    np.testing.assert_allclose(pose[:, 7], 2 * np.arctan(h / 2 / 5.0), rtol=1e-6)
    np.testing.assert_allclose(pose[:, 8], 2 * np.arctan(w / 2 / 6.0), rtol=1e-6)
    # scale = mean distance of the valid points to the first camera
    pts = unproject(torch.from_numpy(depth[None]).double(), torch.from_numpy(K[None]),
                    torch.from_numpy(T_first[None]).double())[0]
    valid = torch.from_numpy(depth < 10.0)
    assert scale == pytest.approx(float(pts[valid].norm(dim=-1).mean()), rel=1e-6)


def test_unproject_then_project_returns_the_pixels():
    depth, K, _ = _two_cameras()
    pts = unproject(torch.from_numpy(depth[None]).double(), torch.from_numpy(K[None]),
                    torch.eye(4, dtype=torch.float64).expand(1, 2, 4, 4))[0, 0]  # [H, W, 3]
    uvw = pts @ torch.from_numpy(K[0]).T
    uv = uvw[..., :2] / uvw[..., 2:]
    v, u = torch.meshgrid(torch.arange(8.0), torch.arange(10.0), indexing="ij")
    torch.testing.assert_close(uv, torch.stack([u, v], -1).double())
    assert torch.allclose(pts[..., 2], torch.tensor(2.0, dtype=torch.float64))


def test_make_batch_normalises_by_scene_scale_and_masks_far_pixels():
    depth, K, T = _two_cameras()
    T_first, pose, scale = camera_targets(depth, K, T, 10.0)
    data = {"images": np.zeros((1, 2, 8, 10, 3), np.uint8), "depth": depth[None], "K": K[None].astype(np.float32),
            "T_first_cam": T_first[None], "pose_enc": pose[None], "scale": np.array([scale], np.float32)}
    b = make_batch(data, [0], max_depth=10.0)
    assert b["images"].shape == (1, 2, 3, 8, 10)
    assert not b["mask"][0, 1, 0, 0] and b["mask"].sum() == 2 * 8 * 10 - 1
    assert torch.allclose(b["depth"][b["mask"]], torch.tensor(2.0 / scale))
    assert b["points"][b["mask"]].norm(dim=-1).mean().item() == pytest.approx(1.0, rel=1e-5)


def test_losses_are_minimal_at_the_target_and_grow_with_error():
    w = LossWeights()
    gt = torch.rand(2, 2, 9)
    assert camera_loss([gt.clone(), gt.clone()], gt, w).item() == 0.0
    assert camera_loss([gt + 0.5], gt, w).item() > camera_loss([gt + 0.1], gt, w).item() > 0
    target = torch.rand(1, 2, 16, 16, 1) + 0.5
    mask = torch.ones(1, 2, 16, 16, dtype=torch.bool)
    conf = torch.full((1, 2, 16, 16), 2.0)
    exact = dense_loss(target.clone(), conf, target, mask, w)
    assert exact["reg"].item() == 0.0
    assert exact["conf"].item() == pytest.approx(-w.alpha * math.log(2.0), rel=1e-5)  # only the regulariser
    assert exact["grad"].item() < 0
    noisy = dense_loss(target + 0.3 * torch.randn_like(target), conf, target, mask, w)
    assert noisy["reg"] > 0.1 and noisy["conf"] > exact["conf"] and noisy["grad"] > exact["grad"]


def test_quaternion_of_a_rotation_matches_mujoco():
    """The numpy rotation -> quaternion (no physics library in the core) gives MuJoCo's answer,
    including the rotations by pi where the trace branch does not apply."""
    mujoco = pytest.importorskip("mujoco")
    rng = np.random.default_rng(0)
    quats = [q / np.linalg.norm(q) for q in rng.normal(size=(200, 4))] + [np.array(q, float) for q in (
        [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1])]
    for q in quats:
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, q)
        ref = np.zeros(4)
        mujoco.mju_mat2Quat(ref, R)
        ref = -ref if ref[0] < 0 else ref
        mine = _quat_xyzw(R.reshape(3, 3))
        np.testing.assert_allclose(mine, [ref[1], ref[2], ref[3], ref[0]], atol=1e-12)
        assert mine[3] >= 0


def lr_factor(progress, warmup_frac):
    return warmup_cosine_fraction(progress, warmup_frac=warmup_frac)


def test_lr_schedule_warms_up_then_decays_to_zero():
    assert lr_factor(0.0, 0.1) < lr_factor(0.05, 0.1) < lr_factor(0.1, 0.1) == pytest.approx(1.0)
    assert lr_factor(0.55, 0.1) == pytest.approx(0.5)
    assert lr_factor(1.0, 0.1) == pytest.approx(0.0, abs=1e-12)


def test_config_round_trips_through_its_json_dict():
    cfg = GeometryPretrainConfig.tiny(renders=8, steps=5, loss=LossWeights(camera=2.0), cameras=("primary",))
    again = GeometryPretrainConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg and again.render_spec("train").key() == cfg.render_spec("train").key()
    assert cfg.render_spec("train").seed_base != cfg.render_spec("heldout").seed_base
    assert GeometryPretrainConfig.full().vggt_config == VGGTConfig.full()


@pytest.mark.parametrize("overrides, needle", [
    ({"renders": 0}, "renders"),
    ({"steps": -3}, "steps"),
    ({"time_budget_min": 0}, "time_budget_min"),
    ({"lr": "fast"}, "lr"),
    ({"vggt": {"img_size": 100}}, "img_size"),
    ({"batch": 4}, "unknown field\\(s\\) ['batch'].*did you mean batch_size"),
    ({"loss": {"camera_weight": 1.0}}, "camera_weight"),
    ({"loss": {"object": -1.0}}, "object"),
    ({"object_sigma": 0}, "object_sigma"),
    ({"object_min_pixels": 0}, "object_min_pixels"),
])
def test_bad_config_values_are_errors_naming_them(overrides, needle):
    with pytest.raises(ValueError, match=needle.replace("[", r"\[").replace("]", r"\]")):
        GeometryPretrainConfig.from_dict(overrides)


def test_cli_object_weight_flag_sets_the_loss_weight(tmp_path):
    from mix3d_core.cli.main import build_parser
    from mix3d_core.cli.pretrain_geometry import build_config

    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps({"loss": {"camera": 2.0}}))
    args = build_parser().parse_args(["pretrain-geometry", "--out", str(tmp_path / "o"), "--config", str(cfg_file),
                                      "--object-weight", "0"])
    cfg = build_config(args)
    assert cfg.loss.object == 0.0 and cfg.loss.camera == 2.0  # the flag keeps --config's other weights
    assert GeometryPretrainConfig.tiny().loss.object > 0  # the object head is on by default


def test_cli_bad_arguments_fail_with_a_clear_message(tmp_path, capsys):
    assert main(["pretrain-geometry", "--out", str(tmp_path / "o"), "--steps", "0"]) == 2
    assert "steps must be a positive integer" in capsys.readouterr().err
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"renders": 4, "stepz": 3}))
    assert main(["pretrain-geometry", "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "stepz" in capsys.readouterr().err
    cfg.write_text("{not json")
    assert main(["pretrain-geometry", "--out", str(tmp_path / "o"), "--config", str(cfg)]) == 2
    assert "is not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing is written before the arguments are valid


@pytest.mark.slow
def test_short_pretraining_beats_mean_depth_and_checkpoint_round_trips(tmp_path, monkeypatch):
    torch.set_num_threads(1)
    vggt = dataclasses.replace(VGGTConfig.tiny(), img_size=56)  # 4x4 patches keep the test short
    cfg = GeometryPretrainConfig.tiny(vggt=vggt, renders=12, heldout=4, steps=80, batch_size=2,
                                      snapshot_every=2, log_every=10, png_samples=2)
    out = tmp_path / "geo"
    result = pretrain_geometry(cfg, out, progress=False)
    m = json.loads((out / "metrics.json").read_text())
    d = m["heldout"]["depth"]
    assert d["model"]["pixels"] > 0
    assert d["model"]["abs_rel"] < d["per_image_mean"]["abs_rel"]
    assert d["model"]["abs_rel"] < d["train_mean"]["abs_rel"]
    assert m["ratios"]["abs_rel_model_over_per_image_mean"] < 1.0
    curve = m["train"]["loss_curve"]
    assert m["train"]["steps"] == 80 and curve[-1]["step"] == 80
    assert curve[-1]["total"] < curve[0]["total"]
    assert set(m["renders"]["train_seeds"]).isdisjoint(range(m["renders"]["heldout_seeds"][0],
                                                            m["renders"]["heldout_seeds"][1] + 1))
    assert (out / "depth_predictions.png").stat().st_size > 0
    objects = m["heldout"]["objects"]  # trained jointly by default; its files sit beside the checkpoint
    assert objects["view"] == 0 and set(objects["mask_soft_iou"]) == {"model", "train_mean_map"}
    assert (out / "object_head.safetensors").is_file() and (out / "object_head.json").is_file()
    assert "object_centre" in curve[-1] and "object_mask" in curve[-1]
    # the object lift is fitted after training, beside the head, and scored on the held-out renders
    lift = m["heldout"]["object_lift"]
    assert (out / "object_lift.safetensors").is_file() and (out / "object_lift.json").is_file()
    assert lift["train_renders"] == 12 and lift["view"] == 0
    assert (lift["heldout_objects_in_view"] > 0) == (lift["xy_err_cm"]["model"]["mean"] is not None)

    loaded = load_vggt(out)
    assert loaded.config == result.model.config
    heldout = np.load(next(out.glob("renders-heldout-*.npz")), allow_pickle=False)
    images = make_batch({k: heldout[k] for k in heldout.files}, [0, 1], cfg.max_depth)["images"]
    with torch.no_grad():
        a, b = result.model(images), loaded(images)
    for key in ("pose_enc", "depth", "depth_conf", "world_points", "world_points_conf"):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=1e-6)

    # a re-run with the same render settings reads the .npz caches instead of the sim
    def no_sim(*args, **kwargs):
        raise AssertionError("renders should come from the cache")

    monkeypatch.setattr(geometry_data, "render_set", no_sim)
    # --lift-only refits the same lift from the checkpoint and its caches, and records it
    saved = load_file(str(out / "object_lift.safetensors"))
    refit = fit_lift_for_checkpoint(out, progress=False)
    for k, v in load_file(str(out / "object_lift.safetensors")).items():
        torch.testing.assert_close(v, saved[k], rtol=0, atol=1e-6)
    assert json.loads((out / "metrics.json").read_text())["heldout"]["object_lift"] == refit
    again = pretrain_geometry(GeometryPretrainConfig.from_dict({"steps": 2, "png_samples": 0, "loss": {"object": 0.0}}, base=cfg),
                              out, progress=False)
    assert again.metrics["renders"]["train"] == 12 and again.metrics["train"]["steps"] == 2
    # without an object head no stale one is left beside the new weights
    assert again.object_head is None and "objects" not in again.metrics["heldout"]
    assert not (out / "object_head.safetensors").exists() and not (out / "object_lift.safetensors").exists()


def _tiny_render_set(n: int = 4, size: int = 28) -> dict[str, np.ndarray]:
    """A synthetic render set in `load_or_render`'s layout (2 views, one object), for loop tests."""
    rng = np.random.default_rng(0)
    eye = np.broadcast_to(np.eye(4, dtype=np.float32), (n, 2, 4, 4)).copy()
    K = np.broadcast_to(np.array([[20.0, 0, size / 2], [0, 20.0, size / 2], [0, 0, 1]], np.float32),
                        (n, 2, 3, 3)).copy()
    seg = np.zeros((n, 2, size, size), np.uint8)
    seg[:, :, 10:16, 10:16] = 1
    return {"images": rng.integers(0, 255, (n, 2, size, size, 3), dtype=np.uint8),
            "depth": rng.uniform(0.5, 1.5, (n, 2, size, size)).astype(np.float32),
            "K": K, "T_first_cam": eye, "T_world_cam": eye, "pose_enc": np.zeros((n, 2, 9), np.float32),
            "scale": np.ones(n, np.float32), "seeds": np.arange(n), "steps": np.zeros(n, np.int64),
            "task_ids": np.zeros(n, np.int64), "seg": seg,
            "obj_world": np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (n, 1, 1))[:, :, :],
            "object_names": np.array(["cube"])}


def test_dense_every_runs_the_dpt_heads_only_on_every_kth_step(monkeypatch):
    """With dense_every=3 the depth and point heads run on steps 1, 4, 7 and nothing else, the
    aggregator trains every step, and each logged loss is the mean over the steps that computed it."""
    from mix3d_core.pretrain import geometry as G
    from mix3d_core.pretrain.object_targets import ObjectHead

    torch.manual_seed(0)
    vggt = dataclasses.replace(VGGTConfig.tiny(), img_size=28)
    cfg = GeometryPretrainConfig.tiny(vggt=vggt, renders=4, steps=7, batch_size=2, dense_every=3, log_every=7,
                                      png_samples=0)
    model = VGGT(vggt)
    head = ObjectHead(vggt.feature_dim, 1)
    calls: list[tuple[int, bool]] = []
    real_forward = VGGT.forward

    def spy(self, images, dense=True):
        calls.append((len(calls) + 1, dense))
        return real_forward(self, images, dense=dense)

    monkeypatch.setattr(VGGT, "forward", spy)
    depth_before = [p.detach().clone() for p in model.depth_head.parameters()]
    run = G.train_geometry(model, _tiny_render_set(), cfg, progress=False, head=head)
    assert [step for step, dense in calls if dense] == [1, 4, 7]
    assert run["steps"] == 7 and len(run["loss_curve"]) == 1
    row = run["loss_curve"][0]
    assert {"depth", "point", "camera", "object_centre", "total"} <= set(row)
    # the depth head is updated (it ran on the dense steps) ...
    assert any(not torch.equal(a, b) for a, b in zip(depth_before, model.depth_head.parameters()))
    # ... and a token-only forward has no depth / point outputs at all
    with torch.no_grad():
        out = real_forward(model, torch.rand(1, 2, 3, 28, 28), dense=False)
    assert "pose_enc" in out and "depth" not in out and "world_points" not in out


def test_curve_row_averages_each_loss_over_its_own_steps():
    from mix3d_core.pretrain.geometry import _curve_row

    row = _curve_row(8, 1e-3, 2.5, {"total": (8.0, 4), "depth": (3.0, 1)})
    assert row == {"step": 8, "lr": 1e-3, "seconds": 2.5, "total": 2.0, "depth": 3.0}


def test_init_from_starts_from_the_checkpoint_and_refuses_a_mismatch(tmp_path):
    from mix3d_core.models.vggt import save_vggt
    from mix3d_core.pretrain.geometry import _initialise
    from mix3d_core.pretrain.object_targets import ObjectHead, save_object_head

    vggt = dataclasses.replace(VGGTConfig.tiny(), img_size=28)
    torch.manual_seed(1)
    source, source_head = VGGT(vggt), ObjectHead(vggt.feature_dim, 2)
    save_vggt(source, tmp_path / "src")
    save_object_head(source_head, tmp_path / "src", ["a", "b"], 14, 1.0)
    torch.manual_seed(2)
    model, head = VGGT(vggt), ObjectHead(vggt.feature_dim, 2)
    _initialise(model, head, tmp_path / "src", ["a", "b"])
    for a, b in zip(model.state_dict().values(), source.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.equal(head.proj.weight, source_head.proj.weight)
    with pytest.raises(ValueError, match="object head for"):
        _initialise(VGGT(vggt), ObjectHead(vggt.feature_dim, 2), tmp_path / "src", ["a", "c"])
    with pytest.raises(ValueError, match="VGGT config differs"):
        _initialise(VGGT(dataclasses.replace(vggt, img_size=56)), None, tmp_path / "src", ["a", "b"])


def test_cli_init_must_name_a_checkpoint(tmp_path, capsys):
    assert main(["pretrain-geometry", "--out", str(tmp_path / "o"), "--init", str(tmp_path / "nothing")]) == 2
    assert "not a pretrain-geometry checkpoint" in capsys.readouterr().err
    assert main(["pretrain-geometry", "--out", str(tmp_path / "o"), "--dense-every", "0"]) == 2
    assert "dense_every must be a positive integer" in capsys.readouterr().err


def test_cli_lift_only_needs_a_checkpoint_with_an_object_head(tmp_path, capsys):
    (tmp_path / "plain").mkdir()
    assert main(["pretrain-geometry", "--out", str(tmp_path / "plain"), "--lift-only", "--quiet"]) == 2
    assert "not a pretrain-geometry checkpoint with an object head" in capsys.readouterr().err
    assert not any((tmp_path / "plain").iterdir())  # nothing written
