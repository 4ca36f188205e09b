"""Run by test_train_ddp.py under torchrun (or alone for the single-process reference).

Toy part: a deterministic policy-shaped module, so one process with global batch G and two with
G/2 each must give the same loss and the same weights after a step. Real part (``--real``): the
tiny VLAPolicy on synthetic bags; every rank must hold identical weights after the steps.
Writes rank<r>.json / rank<r>.safetensors into the output directory.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import nn

from mix3d_core.train import distributed
from mix3d_core.train.config import load_config
from mix3d_core.train.trainer import Trainer


class ToyPolicy(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.mllm = nn.Linear(4, 8)
        self.expert = nn.Linear(8, 3)
        self.vggt = nn.Linear(4, 4).requires_grad_(False)
        self.last_losses: dict[str, float] = {}

    def compute_loss(self, batch):
        pred = self.expert(torch.tanh(self.mllm(batch["x"])))  # [B, 3]
        loss = ((pred - batch["y"]) ** 2).mean()
        self.last_losses = {"action": float(loss.detach()), "total": float(loss.detach())}
        return loss

    def save_pretrained(self, path: str) -> None:
        Path(path).mkdir(parents=True, exist_ok=True)
        save_file({k: v.contiguous() for k, v in self.state_dict().items()},
                  str(Path(path) / "model.safetensors"))


def toy_data(n: int = 16):
    g = torch.Generator().manual_seed(0)
    x, y = torch.randn(n, 4, generator=g), torch.randn(n, 3, generator=g)
    return [{"x": x[i], "y": y[i]} for i in range(n)]


def toy_collate(samples):
    return {"x": torch.stack([s["x"] for s in samples]), "y": torch.stack([s["y"] for s in samples])}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--global-batch", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2)
    ap.add_argument("--real-data", default="")
    args = ap.parse_args()
    out = Path(args.out)
    info = distributed.setup("auto")
    world = info.world_size
    common = dict(max_steps=args.steps, batch_size=args.global_batch // world, num_workers=0,
                  warmup_steps=0, val_every=1000, save_every=1000, log_every=1, grad_clip=1.0)
    torch.manual_seed(0)
    toy = ToyPolicy()
    cfg = load_config("tiny", overrides={**common, "out": str(out / f"toy_ckpt_w{world}"),
                                         "lr_mllm": 1e-2, "lr_expert": 5e-2})
    res = Trainer(cfg, toy, toy_data(), None, collate_fn=toy_collate, dist_info=info).fit()
    result = {"world": world, "toy_losses": [r["total"] for r in res.history]}
    tensors = {f"toy.{k}": v.detach().clone() for k, v in toy.state_dict().items()}
    if args.real_data:
        from mix3d_core.data import collate
        from mix3d_core.train.run import build_datasets, build_policy, fit_normalizers

        cfg = load_config("tiny", overrides={**common, "out": str(out / "real_ckpt"),
                                             "data": args.real_data, "val_fraction": 0.0})
        torch.manual_seed(0)
        policy = build_policy(cfg)
        train_ds, _ = build_datasets(cfg, policy.config)
        fit_normalizers(policy, train_ds)
        res = Trainer(cfg, policy, train_ds, None, collate_fn=collate, dist_info=info).fit()
        result["real_losses"] = [r["total"] for r in res.history]
        tensors.update({f"real.{k}": v.detach().clone().contiguous()
                        for k, v in policy.state_dict().items() if v.is_floating_point()})
    save_file(tensors, str(out / f"rank{info.rank}_w{world}.safetensors"))
    (out / f"rank{info.rank}_w{world}.json").write_text(json.dumps(result))
    distributed.teardown(info)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
