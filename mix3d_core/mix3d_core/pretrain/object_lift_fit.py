"""Fit the object lift (`models/vggt/object_lift.py`) of a trained VGGT + object head on the
geometry pretraining's labelled renders, and score it on the held-out renders.

The lift reads the head's soft-argmax in the policy's first view (`GeoObjectTokens` lifts
`heatmap_summary(...)[:, 0]`), so the fit uses the same quantity from the same tokens: the
aggregator's last layer (`forward_with_tokens`, the tokens `GeometryEncoder` hands the policy),
`heatmap_summary` of the head's logits in view `view`. An object counts in a render where it is
present in that view (`object_targets`: projected inside, in front, >= min_pixels labelled pixels).
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mix3d_core.models.object_tokens import heatmap_summary
from mix3d_core.models.vggt import VGGT
from mix3d_core.models.vggt.object_head import ObjectHead
from mix3d_core.models.vggt.object_lift import ObjectLift, lift_from_fit

from .geometry_data import make_batch
from .object_targets import forward_with_tokens, object_targets


@torch.no_grad()
def head_soft_argmax(model: VGGT, head: ObjectHead, data: dict[str, np.ndarray], view: int, patch: int,
                     min_pixels: int, batch_size: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render set -> (uv [N, O, 2] in [0, 1] of view `view`, world [N, O, 3], present [N, O])."""
    model.eval()
    head.eval()
    uv, world, present = [], [], []
    n = len(data["seeds"])
    for i in range(0, n, batch_size):
        idx = np.arange(i, min(n, i + batch_size))
        b = make_batch(data, idx, max_depth=float("inf"))
        _, tokens = forward_with_tokens(model, b["images"], dense=False)  # [B, S, P, C]
        grid = int(round(tokens.shape[2] ** 0.5))
        mask_logits, centre_logits = head(tokens)  # [B, S, P, O] each
        uv.append(heatmap_summary(centre_logits, mask_logits, grid)[:, view, :, :2].numpy())
        t = object_targets(data, idx, patch, min_pixels=min_pixels)
        world.append(t["obj_world"].numpy())
        present.append(t["present"][:, view].numpy())
    return np.concatenate(uv), np.concatenate(world), np.concatenate(present)


def fit_lift(model: VGGT, head: ObjectHead, train: dict[str, np.ndarray], heldout: dict[str, np.ndarray],
             view: int, patch: int, min_pixels: int, batch_size: int = 8) -> tuple[ObjectLift, dict[str, Any]]:
    """(the lift fitted on `train`, its held-out x/y errors in cm against each object's
    training-mean position, per object and pooled over objects in view)."""
    names = [str(x) for x in train["object_names"]]
    uv_t, world_t, pres_t = head_soft_argmax(model, head, train, view, patch, min_pixels, batch_size)
    lift = lift_from_fit(uv_t, world_t, pres_t)
    uv_h, world_h, pres_h = head_soft_argmax(model, head, heldout, view, patch, min_pixels, batch_size)
    with torch.no_grad():
        pred = lift(torch.from_numpy(uv_h)).numpy()  # [N, O, 3]
    err_all, base_all, per, base = [], [], {}, {}
    for k, name in enumerate(names):
        m = pres_h[:, k]
        if not m.any() or not pres_t[:, k].any():
            continue
        mean_k = world_t[pres_t[:, k], k, :2].mean(0)  # [2]
        e = 100 * np.linalg.norm(pred[m, k, :2] - world_h[m, k, :2], axis=1)
        eb = 100 * np.linalg.norm(mean_k[None] - world_h[m, k, :2], axis=1)
        per[name], base[name] = float(e.mean()), float(eb.mean())
        err_all.append(e), base_all.append(eb)
    e, eb = (np.concatenate(x) if x else np.zeros(0) for x in (err_all, base_all))
    metrics = {"view": view, "train_renders": len(uv_t), "heldout_objects_in_view": int(e.size),
               "objects_fitted": [n for n, f in zip(names, lift.fitted.tolist()) if f],
               "xy_err_cm": {"model": {"mean": float(e.mean()) if e.size else None,
                                       "median": float(np.median(e)) if e.size else None, "by_object": per},
                             "train_mean_xy": {"mean": float(eb.mean()) if eb.size else None, "by_object": base}}}
    return lift, metrics


__all__ = ["fit_lift", "head_soft_argmax"]
