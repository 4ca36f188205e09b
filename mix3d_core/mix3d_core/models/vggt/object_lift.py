"""Object lift: each object's soft-argmax in the primary view -> its world position, per object.

Why (docs/tiny-recipe-log.md, "Where the scene information is lost"): the DiT expert given the object
head's (u, v) plans its first step to 3.1 cm, given the same (u, v) lifted to table x/y to 1.8 cm
(privileged poses: 0.95 cm). For a fixed camera the image-to-table map of one object (one height
above the table) is smooth, so a quadratic least-squares map per object, fitted on the geometry
pretraining's labelled renders, is enough: the probe scenes' held-out error with it is 0.8 cm.
The lift is frozen with the head it reads (fitted after the head, saved beside it).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

LIFT_WEIGHTS, LIFT_CONFIG = "object_lift.safetensors", "object_lift.json"
MIN_SCENES = 12  # per object: a quadratic in (u, v) has 6 coefficients per output


def quadratic(uv: Tensor) -> Tensor:
    """[..., 2] -> [..., 6]: 1, u, v, u^2, v^2, uv."""
    u, v = uv[..., 0], uv[..., 1]
    return torch.stack([torch.ones_like(u), u, v, u * u, v * v, u * v], -1)


def fit_object_lift(uv: np.ndarray, world: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """uv [N, O, 2] soft-argmax in [0, 1]; world [N, O, 3]; visible [N, O] bool (in the view, not
    parked). -> (W [O, 6, 3], fitted [O] bool). An object seen in fewer than MIN_SCENES scenes gets
    no map (its lifted position is then the mean of the others' fits: zeros after normalising)."""
    uv, world, visible = np.asarray(uv, np.float64), np.asarray(world, np.float64), np.asarray(visible, bool)
    n, o, _ = uv.shape
    W, fitted = np.zeros((o, 6, 3)), np.zeros(o, bool)
    for k in range(o):
        m = visible[:, k] & np.isfinite(world[:, k]).all(-1)
        if m.sum() < MIN_SCENES:
            continue
        X = quadratic(torch.from_numpy(uv[m, k])).numpy()
        W[k], *_ = np.linalg.lstsq(X, world[m, k], rcond=None)
        fitted[k] = True
    return W.astype(np.float32), fitted


class ObjectLift(nn.Module):
    """Frozen per-object quadratic maps (buffers): uv [B, O, 2] -> world [B, O, 3], and the same
    normalised by the fit's world mean and spread (what a token should see)."""

    def __init__(self, weights: Tensor, fitted: Tensor, mean: Tensor, std: Tensor) -> None:
        super().__init__()
        self.register_buffer("weights", weights.float())  # [O, 6, 3]
        self.register_buffer("fitted", fitted.bool())  # [O]
        self.register_buffer("mean", mean.float())  # [3]
        self.register_buffer("std", std.float().clamp_min(1e-6))  # [3]

    @classmethod
    def unfitted(cls, num_objects: int) -> "ObjectLift":
        """A lift with no object fitted (every object lifted to the mean, the origin): the buffers a
        checkpoint's saved lift is loaded into, and a policy built without a VGGT checkpoint."""
        return cls(torch.zeros(num_objects, 6, 3), torch.zeros(num_objects, dtype=torch.bool), torch.zeros(3),
                   torch.ones(3))

    @property
    def num_objects(self) -> int:
        return int(self.weights.shape[0])

    def forward(self, uv: Tensor) -> Tensor:
        xyz = torch.einsum("bof,ofc->boc", quadratic(uv.float()), self.weights)  # [B, O, 3]
        return torch.where(self.fitted[None, :, None], xyz, self.mean.expand_as(xyz))

    def derivative(self, uv: Tensor, duv: Tensor) -> Tensor:
        """The world-space rate of change [B, O, 3] of the lift at uv [B, O, 2] along duv [B, O, 2]
        (the derivative of `quadratic`'s features, exact). Not through forward: its hooks (the
        failure-stage benchmark's tap and hold) see positions only."""
        u, v, du, dv = uv[..., 0].float(), uv[..., 1].float(), duv[..., 0].float(), duv[..., 1].float()
        feats = torch.stack([torch.zeros_like(u), du, dv, 2 * u * du, 2 * v * dv, u * dv + v * du], -1)  # [B, O, 6]
        out = torch.einsum("bof,ofc->boc", feats, self.weights)  # [B, O, 3]
        return torch.where(self.fitted[None, :, None], out, torch.zeros_like(out))

    def normalised(self, uv: Tensor) -> Tensor:
        return (self(uv) - self.mean) / self.std  # [B, O, 3] (through __call__: forward hooks see it)


def save_object_lift(lift: ObjectLift, directory: str | Path, object_names, heldout_cm: dict | None = None) -> Path:
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.contiguous().cpu() for k, v in lift.state_dict().items()}, str(out / LIFT_WEIGHTS))
    meta = {"object_names": list(object_names), "map": "quadratic in the primary view's soft-argmax (u, v)",
            "heldout_xy_cm": heldout_cm or {}}
    (out / LIFT_CONFIG).write_text(json.dumps(meta, indent=2) + "\n")
    return out / LIFT_WEIGHTS


def load_object_lift(directory: str | Path) -> tuple[ObjectLift, dict]:
    d = Path(directory)
    if not (d / LIFT_WEIGHTS).is_file() or not (d / LIFT_CONFIG).is_file():
        raise FileNotFoundError(f"no object lift in {d}: expected {LIFT_WEIGHTS} and {LIFT_CONFIG}")
    t = load_file(str(d / LIFT_WEIGHTS))
    return ObjectLift(t["weights"], t["fitted"], t["mean"], t["std"]), json.loads((d / LIFT_CONFIG).read_text())


def lift_from_fit(uv: np.ndarray, world: np.ndarray, visible: np.ndarray) -> ObjectLift:
    W, fitted = fit_object_lift(uv, world, visible)
    pts = np.asarray(world, np.float64)[np.asarray(visible, bool) & np.isfinite(world).all(-1)]  # [M, 3]
    return ObjectLift(torch.from_numpy(W), torch.from_numpy(fitted), torch.from_numpy(pts.mean(0)),
                      torch.from_numpy(pts.std(0)))


__all__ = ["LIFT_CONFIG", "LIFT_WEIGHTS", "ObjectLift", "fit_object_lift", "lift_from_fit", "load_object_lift",
           "quadratic", "save_object_lift"]
