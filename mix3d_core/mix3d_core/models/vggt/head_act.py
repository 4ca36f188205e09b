"""Output activations of the VGGT heads (pose encoding and dense maps), as in the official heads."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

POSE_ACTS = ("linear", "inv_log", "exp", "relu")
DENSE_ACTS = ("norm_exp", "norm", "exp", "relu", "inv_log", "xy_inv_log", "sigmoid", "linear")
# confidence [N, H, W] -> activated confidence [N, H, W]; "expp1" keeps c >= 1 (the aleatoric loss)
_CONF_FNS = {"expp1": lambda c: 1 + c.exp(), "expp0": torch.exp, "sigmoid": torch.sigmoid, "linear": lambda c: c}
CONF_ACTS = tuple(_CONF_FNS)


def inverse_log_transform(y: Tensor) -> Tensor:
    """sign(y) * (exp(|y|) - 1): undoes the log compression of large coordinates."""
    return torch.sign(y) * torch.expm1(torch.abs(y))


def _pose_act(x: Tensor, act: str) -> Tensor:
    if act == "linear":
        return x
    if act == "inv_log":
        return inverse_log_transform(x)
    if act == "exp":
        return torch.exp(x)
    if act == "relu":
        return F.relu(x)
    raise ValueError(f"unknown pose activation {act!r}; choose one of {POSE_ACTS}")


def activate_pose(enc: Tensor, trans_act: str = "linear", quat_act: str = "linear", fl_act: str = "linear") -> Tensor:
    """enc [..., 9] = [translation 3, quaternion 4, field of view 2] -> activated [..., 9]."""
    t = _pose_act(enc[..., :3], trans_act)
    q = _pose_act(enc[..., 3:7], quat_act)
    fl = _pose_act(enc[..., 7:], fl_act)
    return torch.cat([t, q, fl], dim=-1)


def activate_head(out: Tensor, activation: str = "norm_exp", conf_activation: str = "expp1") -> tuple[Tensor, Tensor]:
    """Dense head output [N, C+1, H, W] -> (values [N, H, W, C], confidence [N, H, W])."""
    fmap = out.permute(0, 2, 3, 1)  # [N, H, W, C+1]
    xyz = fmap[..., :-1]  # [N, H, W, C]
    conf = fmap[..., -1]  # [N, H, W]

    if activation == "norm_exp":
        d = xyz.norm(dim=-1, keepdim=True).clamp(min=1e-8)
        values = xyz / d * torch.expm1(d)
    elif activation == "norm":
        values = xyz / xyz.norm(dim=-1, keepdim=True)
    elif activation == "exp":
        values = torch.exp(xyz)
    elif activation == "relu":
        values = F.relu(xyz)
    elif activation == "inv_log":
        values = inverse_log_transform(xyz)
    elif activation == "xy_inv_log":
        xy, z = xyz.split([2, 1], dim=-1)
        z = inverse_log_transform(z)
        values = torch.cat([xy * z, z], dim=-1)
    elif activation == "sigmoid":
        values = torch.sigmoid(xyz)
    elif activation == "linear":
        values = xyz
    else:
        raise ValueError(f"unknown dense activation {activation!r}; choose one of {DENSE_ACTS}")

    if conf_activation not in _CONF_FNS:
        raise ValueError(f"unknown confidence activation {conf_activation!r}; choose one of {CONF_ACTS}")
    return values, _CONF_FNS[conf_activation](conf)
