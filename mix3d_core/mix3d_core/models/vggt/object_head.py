"""The object head of geometry pretraining: per patch token, object mask and centre logits.

`ObjectHead` (LayerNorm + one Linear per token, deliberately weak so the information has to be in
the tokens) reads VGGT's last-layer patch tokens and gives, per patch and object class, a mask
logit and a centre logit; the softmax of the centre logits over a view's patches is the object's
centre heatmap and its soft-argmax the centre in pixels. It is trained by
`mix3d_core.pretrain.object_targets` and saved next to the VGGT checkpoint; the policy reads it
frozen (`mix3d_core.models.object_tokens`).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

HEAD_WEIGHTS, HEAD_CONFIG = "object_head.safetensors", "object_head.json"


class ObjectHead(nn.Module):
    """Tokens [..., dim_in] -> (mask logits, centre logits), each [..., num_objects]."""

    def __init__(self, dim_in: int, num_objects: int) -> None:
        super().__init__()
        if dim_in <= 0 or num_objects <= 0:
            raise ValueError(f"ObjectHead needs dim_in > 0 and num_objects > 0, got {dim_in}, {num_objects}")
        self.num_objects = num_objects
        self.norm = nn.LayerNorm(dim_in)
        self.proj = nn.Linear(dim_in, 2 * num_objects)

    def forward(self, tokens: Tensor) -> tuple[Tensor, Tensor]:
        out = self.proj(self.norm(tokens))
        return out[..., :self.num_objects], out[..., self.num_objects:]


def patch_centres(h: int, w: int, patch: int, dtype=torch.float32) -> Tensor:
    """[P, 2] pixel (u, v) of each patch centre, row-major like the aggregator's patch tokens."""
    c = (patch - 1) / 2.0
    v, u = torch.meshgrid(torch.arange(h // patch, dtype=dtype) * patch + c,
                          torch.arange(w // patch, dtype=dtype) * patch + c, indexing="ij")
    return torch.stack([u.reshape(-1), v.reshape(-1)], -1)


def soft_argmax(centre_logits: Tensor, h: int, w: int, patch: int) -> Tensor:
    """[B, P, O] centre logits of one view -> expected centre [B, O, 2] in pixels."""
    prob = centre_logits.softmax(dim=1)
    return torch.einsum("bpo,pc->boc", prob, patch_centres(h, w, patch, prob.dtype))


def save_object_head(head: ObjectHead, directory: str | Path, object_names, patch: int, sigma: float) -> Path:
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in head.state_dict().items()}, str(out / HEAD_WEIGHTS))
    meta = {"dim_in": head.norm.normalized_shape[0], "object_names": [str(n) for n in object_names],
            "patch_size": patch, "sigma_patches": sigma,
            "outputs": "per patch token: [mask logits (O), centre logits (O)], object order object_names"}
    (out / HEAD_CONFIG).write_text(json.dumps(meta, indent=2) + "\n")
    return out / HEAD_WEIGHTS


def load_object_head(directory: str | Path) -> tuple[ObjectHead, dict[str, Any]]:
    """The head saved by `save_object_head` in `directory` and its metadata (eval mode)."""
    d = Path(directory)
    if not (d / HEAD_WEIGHTS).is_file() or not (d / HEAD_CONFIG).is_file():
        raise FileNotFoundError(f"no object head in {d}: expected {HEAD_WEIGHTS} and {HEAD_CONFIG}")
    meta = json.loads((d / HEAD_CONFIG).read_text())
    head = ObjectHead(int(meta["dim_in"]), len(meta["object_names"]))
    head.load_state_dict(load_file(str(d / HEAD_WEIGHTS)), strict=True)
    return head.eval(), meta
