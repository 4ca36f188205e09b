"""Object-centric auxiliary target of geometry pretraining: per-patch object masks and centre heatmaps.

The policy reads VGGT's last-layer patch tokens (`GeometryEncoder.forward`) without knowing which
object the instruction names, so the tokens must say where *every* object is. `ObjectHead`
(LayerNorm + one Linear per token, deliberately weak so the information has to be in the tokens)
reads exactly those tokens and predicts, per patch and object class (the sim's `OBJECTS`):
- a mask logit: the fraction of the patch covered by the object (BCE with the soft fraction);
- a centre logit: softmax over the patches of a view is the object's centre heatmap, trained by
  cross-entropy with a Gaussian of `sigma` patches around the object's projected centre, for the
  objects present in that view. Its soft-argmax is the predicted centre in pixels.

The head itself (and its save / load) lives in `mix3d_core.models.vggt.object_head`: it is saved
next to the VGGT checkpoint (`object_head.safetensors` + `object_head.json`), `load_vggt` never sees
it, and a policy with `PolicyConfig.geo_objects` reads it frozen (`models/object_tokens.py`).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from mix3d_core.models.vggt import VGGT
from mix3d_core.models.vggt.object_head import (HEAD_CONFIG, HEAD_WEIGHTS, ObjectHead, load_object_head,  # noqa: F401
                                                 patch_centres, save_object_head, soft_argmax)


def forward_with_tokens(model: VGGT, images: Tensor, dense: bool = True) -> tuple[dict, Tensor]:
    """VGGT's outputs and its last aggregator layer's patch tokens [B, S, P, 2C], from one pass.

    A forward hook, not a copy of `VGGT.forward`, so the tokens are exactly what the heads (and
    `GeometryEncoder`, which asks the aggregator for layer -1 only) see."""
    captured: dict[str, Any] = {}
    handle = model.aggregator.register_forward_hook(lambda mod, inp, out: captured.setdefault("out", out))
    try:
        pred = model(images, dense=dense)
    finally:
        handle.remove()
    tokens_list, start = captured["out"]
    return pred, tokens_list[-1][:, :, start:]


def project(points: Tensor, K: Tensor, T_world_cam: Tensor) -> tuple[Tensor, Tensor]:
    """World points [B, O, 3] into cameras K [B, S, 3, 3], T_world_cam [B, S, 4, 4] ->
    pixels [B, S, O, 2] (OpenCV: pixel centres on integers) and camera z [B, S, O]."""
    R, t = T_world_cam[..., :3, :3], T_world_cam[..., :3, 3]
    cam = torch.einsum("bsji,bsoj->bsoi", R, points[:, None] - t[:, :, None])  # R^T (X - t)
    z = cam[..., 2]
    uvw = torch.einsum("bsij,bsoj->bsoi", K, cam)
    return uvw[..., :2] / z.clamp(min=1e-6)[..., None], z


def object_targets(data: dict[str, np.ndarray], idx, patch: int, sigma: float = 1.0,
                   min_pixels: int = 4) -> dict[str, Tensor]:
    """Per-patch object targets of render-set samples `idx` (all views, all O objects):
    frac [B, S, P, O] covered fraction, heat [B, S, P, O] Gaussian (peak 1) around the projected
    centre, present [B, S, O] (centre in the image, in front of the camera and >= `min_pixels`
    labelled pixels), centre_px [B, S, O, 2], obj_world [B, O, 3].

    The centre is the object body's world position projected with the view's K / pose, not the
    mask centroid: the centroid moves when the arm occludes part of the object and sits on the
    visible top face, while the body position is where the object is (what the policy must
    reach, and what the held-out error is measured against); a perfect heatmap is then unbiased."""
    idx = np.asarray(idx)
    seg = torch.from_numpy(data["seg"][idx]).long()  # [B, S, H, W]
    b, s, h, w = seg.shape
    o = len(data["object_names"])
    gh, gw = h // patch, w // patch
    onehot = F.one_hot(seg[:, :, :gh * patch, :gw * patch], o + 1)[..., 1:].float()  # [B, S, H', W', O]
    frac = onehot.reshape(b, s, gh, patch, gw, patch, o).mean((3, 5)).reshape(b, s, gh * gw, o)
    pixels = onehot.sum((2, 3))  # [B, S, O]
    world = torch.from_numpy(data["obj_world"][idx]).float()  # [B, O, 3]
    K = torch.from_numpy(data["K"][idx]).float()
    T = torch.from_numpy(data["T_world_cam"][idx]).float()
    finite = torch.isfinite(world).all(-1)  # [B, O]
    uv, z = project(torch.nan_to_num(world), K, T)
    inside = (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    present = finite[:, None] & (z > 0) & inside & (pixels >= min_pixels)
    d2 = ((patch_centres(h, w, patch)[None, None, :, None] - uv[:, :, None]) ** 2).sum(-1)  # [B, S, P, O]
    heat = torch.exp(-d2 / (2 * (sigma * patch) ** 2)) * present[:, :, None].float()
    return {"frac": frac, "heat": heat, "present": present, "centre_px": uv, "obj_world": world}


def object_loss(mask_logits: Tensor, centre_logits: Tensor, t: dict[str, Tensor]) -> dict[str, Tensor]:
    """Head outputs [B, S, P, O] -> {"mask": BCE with the covered fractions (every patch and
    object), "centre": heatmap cross-entropy over the patches of a view (present objects only)}."""
    mask = F.binary_cross_entropy_with_logits(mask_logits, t["frac"])
    present = t["present"]  # [B, S, O]
    if not bool(present.any()):
        return {"mask": mask, "centre": (centre_logits * 0).sum()}
    logp = F.log_softmax(centre_logits, dim=2)  # over patches
    target = t["heat"] / t["heat"].sum(2, keepdim=True).clamp(min=1e-12)
    ce = -(target * logp).sum(2)  # [B, S, O]
    return {"mask": mask, "centre": ce[present].mean()}


def pixel_to_plane_xy(uv: Tensor, K: Tensor, T_world_cam: Tensor, z: Tensor) -> Tensor:
    """Pixels uv [..., 2] of cameras K [..., 3, 3], T_world_cam [..., 4, 4] -> world x/y [..., 2]
    where the pixel's ray meets the horizontal plane at world height z [...]."""
    pix = torch.cat([uv, torch.ones_like(uv[..., :1])], -1)
    ray = T_world_cam[..., :3, :3] @ (torch.linalg.inv(K) @ pix[..., None])  # [..., 3, 1] world direction
    ray, origin = ray[..., 0], T_world_cam[..., :3, 3]
    # a ray parallel to the plane (never for a camera looking down on the table) gives inf
    lam = (z - origin[..., 2]) / ray[..., 2]
    return origin[..., :2] + lam[..., None] * ray[..., :2]
