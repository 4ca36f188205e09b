"""Held-out evaluation of a geometry-pretrained VGGT against trivial baselines, and a depth PNG.

Depth is predicted in VGGT's normalised units; errors are reported in metres by multiplying
prediction and ground truth by the sample's scene scale (abs-rel is unchanged by that). Baselines
(no image content used):
- `per_image_mean`: every pixel gets the mean ground-truth depth of its own image (an oracle of
  the image's depth level, so it is a strict baseline);
- `train_mean`: the mean training depth of that camera (primary / wrist) everywhere;
- `train_mean_map`: the per-pixel mean training depth map of that camera (the layout prior).
Camera poses are compared with the training-set mean pose encoding of each camera, point maps
with the per-pixel training mean point map.

Objects (`evaluate_objects`, the object head of `object_targets`), on one view (the primary):
- centre error in cm of world x/y: the heatmap's soft-argmax pixel, lifted to the world by
  intersecting its camera ray with the horizontal plane at the object's true centre height (so
  the error is the image localisation alone, not a height guess), against the true body x/y;
  baseline `train_mean_xy`: the object's mean training x/y (where that object is on average);
- per-patch mask soft IoU (sum min / sum max of predicted and true covered fractions, per object
  class, then averaged over classes) against `train_mean_map`, the per-patch training mean mask.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from mix3d_core.models.vggt import VGGT

from .geometry_data import make_batch
from .geometry_losses import DepthErrorMeter, quat_angle_deg
from .object_targets import ObjectHead, forward_with_tokens, object_targets, pixel_to_plane_xy, soft_argmax


def _chunks(n: int, size: int):
    for i in range(0, n, size):
        yield np.arange(i, min(i + size, n))


def train_statistics(train: dict[str, np.ndarray], max_depth: float, chunk: int = 16) -> dict[str, Tensor]:
    """Per-camera means of the training targets: depth [S], depth map [S, H, W], points map
    [S, H, W, 3], pose encoding [S, 9]."""
    n, s, h, w = train["depth"].shape
    d_sum, cnt = torch.zeros(s, h, w, dtype=torch.float64), torch.zeros(s, h, w, dtype=torch.float64)
    p_sum = torch.zeros(s, h, w, 3, dtype=torch.float64)
    for idx in _chunks(n, chunk):
        b = make_batch(train, idx, max_depth)
        m = b["mask"].double()  # [B, S, H, W]
        d_sum += (b["depth"] * m).sum(0)
        p_sum += (b["points"] * m[..., None]).sum(0)
        cnt += m.sum(0)
    per_view = d_sum.sum((1, 2)) / cnt.sum((1, 2)).clamp(min=1)  # [S]
    pts_view = p_sum.sum((1, 2)) / cnt.sum((1, 2)).clamp(min=1)[:, None]  # [S, 3]
    seen = cnt > 0
    depth_map = torch.where(seen, d_sum / cnt.clamp(min=1), per_view[:, None, None])  # [S, H, W]
    points_map = torch.where(seen[..., None], p_sum / cnt.clamp(min=1)[..., None], pts_view[:, None, None])
    return {"depth": per_view.float(), "depth_map": depth_map.float(), "points_map": points_map.float(),
            "pose_enc": torch.from_numpy(train["pose_enc"]).mean(0)}


class _PoseMeter:
    def __init__(self) -> None:
        self.t = self.r = self.fov = self.n = 0.0

    def update(self, pred: Tensor, gt: Tensor) -> None:
        """pred / gt [B, S, 9]; frame 0 (the reference, identity by construction) is skipped if S > 1."""
        if gt.shape[1] > 1:
            pred, gt = pred[:, 1:], gt[:, 1:]
        self.t += float((pred[..., :3] - gt[..., :3]).norm(dim=-1).sum())
        self.r += float(quat_angle_deg(pred[..., 3:7], gt[..., 3:7]).sum())
        self.fov += float(torch.rad2deg((pred[..., 7:] - gt[..., 7:]).abs()).mean(-1).sum())
        self.n += gt.shape[0] * gt.shape[1]

    def result(self) -> dict[str, float]:
        n = max(self.n, 1)
        return {"translation_err": self.t / n, "rotation_err_deg": self.r / n, "fov_err_deg": self.fov / n}


@torch.no_grad()
def evaluate(model: VGGT, train: dict[str, np.ndarray], heldout: dict[str, np.ndarray],
             max_depth: float, batch_size: int = 4) -> dict[str, Any]:
    """Depth / camera / point-map errors of `model` and the baselines on render set `heldout`."""
    model.eval()
    stats = train_statistics(train, max_depth)
    s = heldout["depth"].shape[1]
    depth = {k: DepthErrorMeter() for k in ("model", "per_image_mean", "train_mean", "train_mean_map")}
    by_cam = [DepthErrorMeter() for _ in range(s)]
    pose = {k: _PoseMeter() for k in ("model", "train_mean")}
    pts = {"model": [0.0, 0], "train_mean_map": [0.0, 0]}
    for idx in _chunks(len(heldout["seeds"]), batch_size):
        b = make_batch(heldout, idx, max_depth)
        pred = model(b["images"])
        gt, m, sc = b["depth"], b["mask"], b["scale"]
        mf = m.float()
        img_mean = (gt * mf).sum((2, 3)) / mf.sum((2, 3)).clamp(min=1)  # [B, S]
        if "depth" in pred:  # (a config without a depth head still gets its baselines)
            pd = pred["depth"][..., 0]  # [B, S, H, W]
            depth["model"].update(pd, gt, m, sc)
            for v in range(s):
                by_cam[v].update(pd[:, v:v + 1], gt[:, v:v + 1], m[:, v:v + 1], sc)
        depth["per_image_mean"].update(img_mean[..., None, None].expand_as(gt), gt, m, sc)
        depth["train_mean"].update(stats["depth"][None, :, None, None].expand_as(gt), gt, m, sc)
        depth["train_mean_map"].update(stats["depth_map"][None].expand_as(gt), gt, m, sc)
        if "pose_enc" in pred:
            pose["model"].update(pred["pose_enc"], b["pose_enc"])
        pose["train_mean"].update(stats["pose_enc"][None].expand_as(b["pose_enc"]), b["pose_enc"])
        if "world_points" in pred:
            pts["model"][0] += float((pred["world_points"] - b["points"]).norm(dim=-1)[m].sum())
            pts["model"][1] += int(m.sum())
        pts["train_mean_map"][0] += float((stats["points_map"][None] - b["points"]).norm(dim=-1)[m].sum())
        pts["train_mean_map"][1] += int(m.sum())
    cams = [str(c) for c in range(s)]
    return {
        "depth": {k: v.result() for k, v in depth.items() if v.n},
        "depth_model_by_camera": {c: mtr.result() for c, mtr in zip(cams, by_cam) if mtr.n},
        "camera": {k: v.result() for k, v in pose.items() if v.n},
        "points_l2_normalised": {k: v[0] / v[1] for k, v in pts.items() if v[1]},
    }


def _per_object(total: Tensor, count: Tensor, names: list[str]) -> dict[str, Any]:
    """Sums / counts [O] over (sample, object) pairs -> pooled mean, count and per-object means."""
    n = int(count.sum())
    return {"mean": float(total.sum() / n) if n else None, "count": n,
            "by_object": {name: float(t / c) for name, t, c in zip(names, total, count) if c > 0}}


@torch.no_grad()
def evaluate_objects(model: VGGT, head: ObjectHead, train: dict[str, np.ndarray], heldout: dict[str, np.ndarray],
                     view: int, patch: int, sigma: float, min_pixels: int, batch_size: int = 4) -> dict[str, Any]:
    """Object-head errors on view `view` of render set `heldout` against training-set baselines
    (module doc); an object counts where it is present in that view (`object_targets`)."""
    model.eval()
    head.eval()
    names = [str(x) for x in heldout["object_names"]]
    o = len(names)
    xy_sum, xy_n = torch.zeros(o, 2, dtype=torch.float64), torch.zeros(o, dtype=torch.float64)
    frac_sum = None
    for idx in _chunks(len(train["seeds"]), 16):
        t = object_targets(train, idx, patch, sigma, min_pixels)
        pres = t["present"][:, view]  # [B, O]
        xy_sum += (torch.nan_to_num(t["obj_world"][..., :2]) * pres[..., None]).sum(0).double()
        xy_n += pres.sum(0).double()
        f = t["frac"][:, view].sum(0).double()  # [P, O]
        frac_sum = f if frac_sum is None else frac_sum + f
    mean_xy = (xy_sum / xy_n.clamp(min=1)[:, None]).float()  # [O, 2]
    mean_frac = (frac_sum / len(train["seeds"])).float()  # [P, O]
    err = {k: torch.zeros(o, dtype=torch.float64) for k in ("model", "train_mean_xy", "px", "n")}
    iou = {k: torch.zeros(2, o, dtype=torch.float64) for k in ("model", "train_mean_map")}  # (min, max) sums
    h, w = heldout["seg"].shape[-2:]
    for idx in _chunks(len(heldout["seeds"]), batch_size):
        b = make_batch(heldout, idx, max_depth=float("inf"))
        _, tokens = forward_with_tokens(model, b["images"])
        mask_logits, centre_logits = head(tokens[:, view])  # [B, P, O]
        t = object_targets(heldout, idx, patch, sigma, min_pixels)
        pres = t["present"][:, view] & (xy_n > 0)[None]  # an object never seen in training has no baseline
        uv = soft_argmax(centre_logits, h, w, patch)  # [B, O, 2]
        K = torch.from_numpy(heldout["K"][idx, view]).float()[:, None].expand(-1, o, -1, -1)
        T = torch.from_numpy(heldout["T_world_cam"][idx, view]).float()[:, None].expand(-1, o, -1, -1)
        world = torch.nan_to_num(t["obj_world"])  # [B, O, 3]
        pred_xy = pixel_to_plane_xy(uv, K, T, world[..., 2])
        pf = pres.double()
        err["model"] += ((pred_xy - world[..., :2]).norm(dim=-1).nan_to_num(1e3) * 100 * pf).sum(0)
        err["train_mean_xy"] += ((mean_xy[None] - world[..., :2]).norm(dim=-1) * 100 * pf).sum(0)
        err["px"] += ((uv - t["centre_px"][:, view]).norm(dim=-1).nan_to_num(0.0) * pf).sum(0)
        err["n"] += pf.sum(0)
        f = t["frac"][:, view]  # [B, P, O]
        for key, pred in (("model", mask_logits.sigmoid()), ("train_mean_map", mean_frac[None].expand_as(f))):
            iou[key][0] += torch.minimum(pred, f).sum((0, 1)).double()
            iou[key][1] += torch.maximum(pred, f).sum((0, 1)).double()

    def soft_iou(key: str) -> dict[str, Any]:
        inter, union = iou[key]
        by = {name: float(i / u) for name, i, u in zip(names, inter, union) if u > 0}
        return {"mean": float(np.mean(list(by.values()))) if by else None, "by_object": by}

    return {
        "view": view, "object_names": names, "patch_size": patch,
        "centre_xy_err_cm": {"model": _per_object(err["model"], err["n"], names),
                             "train_mean_xy": _per_object(err["train_mean_xy"], err["n"], names)},
        "centre_px_err_model": _per_object(err["px"], err["n"], names),
        "mask_soft_iou": {"model": soft_iou("model"), "train_mean_map": soft_iou("train_mean_map")},
    }


def _colour(x: np.ndarray, valid: np.ndarray, lo: float, hi: float) -> np.ndarray:
    import cv2

    u8 = (np.clip((x - lo) / max(hi - lo, 1e-6), 0, 1) * 255).astype(np.uint8)
    img = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)
    img[~valid] = 0
    return img


@torch.no_grad()
def write_depth_png(model: VGGT, heldout: dict[str, np.ndarray], path: str | Path, samples: int,
                    max_depth: float) -> Path:
    """Rows: (sample, camera); columns: RGB, ground-truth depth, predicted depth, |error| (BGR PNG)."""
    import cv2

    idx = np.arange(min(samples, len(heldout["seeds"])))
    b = make_batch(heldout, idx, max_depth)
    pd = model.eval()(b["images"])["depth"][..., 0].numpy()  # [B, S, H, W]
    gt, m = b["depth"].numpy(), b["mask"].numpy()
    rows = []
    for i in range(len(idx)):
        for v in range(gt.shape[1]):
            valid = m[i, v]
            lo, hi = (gt[i, v][valid].min(), gt[i, v][valid].max()) if valid.any() else (0.0, 1.0)
            rgb = heldout["images"][i, v][..., ::-1]
            err = np.abs(pd[i, v] - gt[i, v])
            rows.append(np.concatenate([rgb, _colour(gt[i, v], valid, lo, hi),
                                        _colour(pd[i, v], np.ones_like(valid), lo, hi),
                                        _colour(err, valid, 0.0, 0.25 * (hi - lo + 1e-6))], axis=1))
    grid = np.concatenate(rows, axis=0)
    grid = cv2.resize(grid, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
    path = Path(path)
    if not cv2.imwrite(str(path), grid):
        raise OSError(f"could not write {path}")
    return path
