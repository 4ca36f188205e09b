"""VGGT's training objective and the held-out geometry metrics.

Objective (VGGT paper section 3.3 / the official `training/loss.py`):
  L = w_cam * L_camera + (L_conf + L_reg + L_grad)_depth + (L_conf + L_reg + L_grad)_points
- L_camera: Huber (the paper; the official code uses L1) on translation, quaternion and FoV of the
  pose encoding, weighted 1 / 1 / 0.5, summed over the camera head's refinement iterations with
  weight gamma^(n - i - 1) and averaged;
- L_conf: aleatoric loss  c * ||x - x_gt|| - alpha * log(c)  on valid pixels (c >= 1 from the
  head's expp1 activation), L_reg the plain ||x - x_gt||, both after dropping the largest
  (1 - valid_range) share of per-pixel errors as outliers;
- L_grad: confidence-weighted L1 of spatial gradients of the error, over 3 scales (the official
  depth "grad" loss; used for the point map too instead of the official normal loss).
The object-centric auxiliary loss (not VGGT's) is in `object_targets`; its weights live here.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class LossWeights:
    camera: float = 5.0
    depth: float = 1.0
    point: float = 1.0
    alpha: float = 0.2  # confidence regulariser
    pose_gamma: float = 0.6  # decay over camera-head iterations (last iteration weight 1)
    huber_delta: float = 0.1  # near-L1 like the official code, but smooth at 0 as the paper's Huber
    valid_range: float = 0.98  # quantile of per-pixel errors kept
    grad_scales: int = 3  # 0 disables the gradient loss
    # object-centric head (`object_targets`): weight of its (centre + object_mask * mask) loss;
    # 0 trains no object head
    object: float = 1.0
    object_mask: float = 1.0

    def __post_init__(self) -> None:
        for name in ("camera", "depth", "point", "alpha", "object", "object_mask"):
            if getattr(self, name) < 0:
                raise ValueError(f"LossWeights.{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.pose_gamma <= 1 or self.huber_delta <= 0:
            raise ValueError("LossWeights.pose_gamma must be in (0, 1] and huber_delta > 0")
        if not 0 < self.valid_range <= 1 or self.grad_scales < 0:
            raise ValueError("LossWeights.valid_range must be in (0, 1] and grad_scales >= 0")


def camera_loss(pose_list: list[Tensor], gt: Tensor, w: LossWeights) -> Tensor:
    """pose_list: [B, S, 9] per refinement iteration; gt [B, S, 9]."""
    n = len(pose_list)
    total = gt.new_zeros(())
    for i, pred in enumerate(pose_list):
        err = F.huber_loss(pred, gt, reduction="none", delta=w.huber_delta)  # [B, S, 9]
        stage = err[..., :3].mean() + err[..., 3:7].mean() + 0.5 * err[..., 7:].mean()
        total = total + w.pose_gamma ** (n - i - 1) * stage
    return total / n


def _keep_quantile(x: Tensor, q: float) -> Tensor:
    if q >= 1 or x.numel() < 1000:
        return x
    thresh = torch.quantile(x.detach().float()[: 1 << 24], q)  # torch.quantile's size limit
    kept = x[x < thresh]
    return kept if kept.numel() > 0 else x


def gradient_loss(err: Tensor, mask: Tensor, conf: Tensor, alpha: float, scales: int) -> Tensor:
    """err [N, H, W, C] (pred - gt), mask [N, H, W], conf [N, H, W]: multi-scale gradient matching."""
    total = err.new_zeros(())
    for k in range(scales):
        st = 2 ** k
        e, m, c = err[:, ::st, ::st], mask[:, ::st, ::st], conf[:, ::st, ::st]
        e = e * m[..., None]
        gx = (e[:, :, 1:] - e[:, :, :-1]).abs().clamp(max=100).sum(-1)  # [N, H, W-1]
        gy = (e[:, 1:] - e[:, :-1]).abs().clamp(max=100).sum(-1)  # [N, H-1, W]
        mx, my = m[:, :, 1:] & m[:, :, :-1], m[:, 1:] & m[:, :-1]
        cx, cy = c[:, :, 1:], c[:, 1:]
        lx = (cx * gx - alpha * torch.log(cx))[mx]
        ly = (cy * gy - alpha * torch.log(cy))[my]
        denom = max(int(m.sum()), 1)
        total = total + (lx.sum() + ly.sum()) / denom
    return total / max(scales, 1)


def dense_loss(pred: Tensor, conf: Tensor, gt: Tensor, mask: Tensor, w: LossWeights) -> dict[str, Tensor]:
    """pred / gt [B, S, H, W, C], conf [B, S, H, W], mask [B, S, H, W] -> conf, reg and grad terms."""
    if mask.sum() < 1:
        zero = (pred * 0).sum()
        return {"conf": zero, "reg": zero, "grad": zero}
    err = pred - gt  # [B, S, H, W, C]
    dist = err.norm(dim=-1)  # [B, S, H, W]
    reg = dist[mask]
    c = conf[mask]
    loss_conf = c * reg - w.alpha * torch.log(c)
    out = {"conf": _keep_quantile(loss_conf, w.valid_range).mean(), "reg": _keep_quantile(reg, w.valid_range).mean()}
    if w.grad_scales:
        b, s, h, wd, ch = err.shape
        out["grad"] = gradient_loss(err.reshape(b * s, h, wd, ch), mask.reshape(b * s, h, wd),
                                    conf.reshape(b * s, h, wd), w.alpha, w.grad_scales)
    else:
        out["grad"] = loss_conf.new_zeros(())
    return out


def vggt_loss(pred: dict, batch: dict[str, Tensor], w: LossWeights) -> dict[str, Tensor]:
    """VGGT outputs + `geometry_data.make_batch` targets -> {"total", "camera", "depth", "point"}."""
    mask = batch["mask"]
    total = batch["depth"].new_zeros(())
    out: dict[str, Tensor] = {}
    if "pose_enc_list" in pred:
        out["camera"] = camera_loss(pred["pose_enc_list"], batch["pose_enc"], w)
        total = total + w.camera * out["camera"]
    if "depth" in pred:
        d = dense_loss(pred["depth"], pred["depth_conf"], batch["depth"][..., None], mask, w)
        out["depth"] = d["conf"] + d["reg"] + d["grad"]
        total = total + w.depth * out["depth"]
    if "world_points" in pred:
        p = dense_loss(pred["world_points"], pred["world_points_conf"], batch["points"], mask, w)
        out["point"] = p["conf"] + p["reg"] + p["grad"]
        total = total + w.point * out["point"]
    out["total"] = total
    return out


class DepthErrorMeter:
    """Pixel-pooled abs-rel and RMSE (metres) over valid pixels, for one depth predictor."""

    def __init__(self) -> None:
        self.abs_rel = self.sq = self.n = 0.0

    def update(self, pred: Tensor, gt: Tensor, mask: Tensor, scale: Tensor) -> None:
        """pred / gt [B, S, H, W] in normalised units, mask [B, S, H, W], scale [B] metres per unit."""
        s = scale.reshape(-1, *([1] * (gt.ndim - 1)))
        p, g = (pred * s)[mask].double(), (gt * s)[mask].double()
        self.abs_rel += float(((p - g).abs() / g).sum())
        self.sq += float(((p - g) ** 2).sum())
        self.n += int(mask.sum())

    def result(self) -> dict[str, float]:
        n = max(self.n, 1)
        return {"abs_rel": self.abs_rel / n, "rmse_m": (self.sq / n) ** 0.5, "pixels": int(self.n)}


def quat_angle_deg(q1: Tensor, q2: Tensor) -> Tensor:
    """Rotation angle between quaternions [..., 4] (any scale; q and -q equal)."""
    dot = (F.normalize(q1, dim=-1) * F.normalize(q2, dim=-1)).sum(-1).abs().clamp(max=1.0)
    return torch.rad2deg(2 * torch.acos(dot))
