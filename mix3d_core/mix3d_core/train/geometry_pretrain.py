"""`mix3d pretrain-geometry`: train a (tiny) VGGT from scratch on multi-view sim renders.

VGGT-1B weights cannot be downloaded here, so the policy's frozen geometry encoder is this
checkpoint instead: VGGT trained with its own supervision (camera pose encoding, depth and point
maps with aleatoric confidence; `geometry_losses`) on renders of the sim's two cameras
(`geometry_data`). With real weights this step is skipped and `load_vggt` is used directly.

Jointly, an object-centric head (`object_targets`) on the aggregator's last-layer patch tokens,
the tokens the policy reads, learns per-patch masks and centre heatmaps of every sim object from
MuJoCo's segmentation render (`loss.object` weights it; 0 trains none): geometry alone does not
make the tokens say where the task objects are.

Outputs in `out`: `model.safetensors` + `config.json` (`save_vggt`, loadable by `load_vggt(out)`),
`object_head.safetensors` + `object_head.json` (`load_object_head(out)`; unknown to `load_vggt`),
`metrics.json` (loss curve, held-out depth / camera / point-map errors and object centre / mask
errors against trivial baselines, `geometry_eval`), `pretrain_config.json`,
`depth_predictions.png`, and the render caches `renders-*.npz`.

The defaults (tiny VGGT, 256 training renders, batch 4, 1500 steps, AdamW 1e-3 warm-up + cosine)
were the checkpoint recipe at 112 px: ~930 CPU-seconds of training (one thread), held-out depth
abs-rel 0.089 against 0.84 for the per-image mean depth and 0.127 for the per-camera mean depth
map. At the tiny config's 224 px a step costs ~4x that (~1.1-1.4 CPU-seconds, batch 4, two views,
object head included; the full-resolution DPT heads dominate), so a full run is budgeted in time
(`--time-budget`; the LR schedule follows it) over more renders (docs/training.md).
On a machine shared with other jobs, `--threads 1` is faster than 2 contended threads.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from mix3d_core.envs import DEFAULT_ENVIRONMENT
from mix3d_core.models.vggt import VGGT, VGGTConfig, save_vggt

from .geometry_data import RenderSpec, load_or_render, make_batch
from .geometry_eval import evaluate, evaluate_objects, write_depth_png
from .geometry_losses import LossWeights, vggt_loss
from .object_targets import (HEAD_CONFIG, HEAD_WEIGHTS, ObjectHead, forward_with_tokens, object_loss, object_targets,
                             save_object_head)

logger = logging.getLogger(__name__)

# Train and held-out scenes never share a sim seed: seed s trains on episodes s*1e6 + [0, 5e5)
# and is evaluated on s*1e6 + 5e5 + [0, 5e5).
_SEED_STRIDE, _HELDOUT_OFFSET = 1_000_000, 500_000


@dataclass(frozen=True)
class GeometryPretrainConfig:
    """Everything one pretraining run needs; `tiny()` is the CPU default."""

    vggt: dict[str, Any] = field(default_factory=lambda: VGGTConfig.tiny().to_dict())
    renders: int = 256  # training samples (one sample = the S cameras of one scene instant)
    heldout: int = 32  # held-out samples, from other sim seeds
    steps: int = 1500
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 0.05
    warmup_frac: float = 0.05
    grad_clip: float = 1.0
    time_budget_min: float | None = None  # caps the training loop (renders and eval not counted)
    seed: int = 0
    cameras: tuple[str, ...] = ("primary", "wrist")  # frame order; the first is VGGT's reference
    tasks: tuple[str, ...] = ()  # empty = all sim tasks
    snapshots_per_episode: int = 4
    snapshot_every: int = 4
    action_noise: float = 0.3
    max_depth: float = 10.0
    loss: LossWeights = field(default_factory=LossWeights)
    log_every: int = 10
    eval_batch_size: int = 4
    png_samples: int = 3  # held-out samples drawn in depth_predictions.png; 0 = no PNG
    # object head targets (`object_targets`; its loss weights are loss.object / loss.object_mask)
    object_sigma: float = 1.0  # centre heatmap Gaussian sigma, in patches
    object_min_pixels: int = 4  # an object with fewer labelled pixels in a view is absent from it
    # "bf16": forward under CPU/CUDA bf16 autocast (losses in fp32). On CPUs with AMX (Sapphire
    # Rapids) a 224 px tiny-VGGT step is ~2.6x faster than fp32; weights and optimizer stay fp32.
    precision: str = "fp32"

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "tasks", tuple(self.tasks))
        if isinstance(self.loss, dict):
            object.__setattr__(self, "loss", LossWeights(**self.loss))
        try:
            vcfg = VGGTConfig.from_dict(self.vggt)
        except (TypeError, ValueError) as err:
            raise ValueError(f"GeometryPretrainConfig.vggt: {err}") from err
        object.__setattr__(self, "vggt", vcfg.to_dict())
        if self.precision not in ("fp32", "bf16"):
            raise ValueError(f"GeometryPretrainConfig.precision must be 'fp32' or 'bf16', got {self.precision!r}")
        for name in ("lr", "weight_decay", "warmup_frac", "grad_clip", "action_noise", "max_depth",
                     "object_sigma"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"GeometryPretrainConfig.{name} must be a number, got {value!r}")
        for name in ("renders", "heldout", "steps", "batch_size", "log_every", "eval_batch_size",
                     "snapshots_per_episode", "snapshot_every"):
            if not isinstance(getattr(self, name), int) or getattr(self, name) <= 0:
                raise ValueError(f"GeometryPretrainConfig.{name} must be a positive integer, got {getattr(self, name)!r}")
        if self.lr <= 0 or self.weight_decay < 0 or self.grad_clip <= 0:
            raise ValueError("GeometryPretrainConfig: lr and grad_clip must be > 0, weight_decay >= 0")
        if not 0 <= self.warmup_frac < 1:
            raise ValueError(f"GeometryPretrainConfig.warmup_frac must be in [0, 1), got {self.warmup_frac}")
        if self.time_budget_min is not None and (not isinstance(self.time_budget_min, (int, float))
                                                 or self.time_budget_min <= 0):
            raise ValueError(f"GeometryPretrainConfig.time_budget_min must be > 0 minutes, got {self.time_budget_min}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"GeometryPretrainConfig.seed must be >= 0, got {self.seed}")
        if self.object_sigma <= 0 or isinstance(self.object_min_pixels, bool) or \
                not isinstance(self.object_min_pixels, int) or self.object_min_pixels < 1:
            raise ValueError("GeometryPretrainConfig: object_sigma must be > 0 and object_min_pixels an int >= 1")
        if self.png_samples < 0:
            raise ValueError(f"GeometryPretrainConfig.png_samples must be >= 0, got {self.png_samples}")
        for name in ("renders", "heldout"):
            if math.ceil(getattr(self, name) / self.snapshots_per_episode) > _HELDOUT_OFFSET:
                raise ValueError(f"GeometryPretrainConfig.{name}: at most {_HELDOUT_OFFSET} episodes per split")
        self.render_spec("train")  # validates the render fields

    @classmethod
    def tiny(cls, **overrides) -> "GeometryPretrainConfig":
        """Tiny VGGT (`VGGTConfig.tiny()`, 224 px) on CPU, with the module doc's default recipe."""
        return cls(**overrides)

    @classmethod
    def full(cls, **overrides) -> "GeometryPretrainConfig":
        """VGGT-1B architecture at 518x518 (GPU; normally skipped in favour of the real weights)."""
        base = dict(vggt=VGGTConfig.full().to_dict(), renders=20000, heldout=500, steps=100000,
                    batch_size=8, lr=2e-4)
        return cls(**{**base, **overrides})

    @property
    def vggt_config(self) -> VGGTConfig:
        return VGGTConfig.from_dict(self.vggt)

    @property
    def primary_view(self) -> int:
        """Index in `cameras` of the view the object metrics are reported for."""
        return self.cameras.index("primary") if "primary" in self.cameras else 0

    def render_spec(self, split: str) -> RenderSpec:
        if split not in ("train", "heldout"):
            raise ValueError(f"split must be 'train' or 'heldout', got {split!r}")
        base = self.seed * _SEED_STRIDE + (_HELDOUT_OFFSET if split == "heldout" else 0)
        return RenderSpec(num=self.renders if split == "train" else self.heldout, seed_base=base,
                          img_size=int(self.vggt["img_size"]), cameras=self.cameras, tasks=self.tasks,
                          snapshots_per_episode=self.snapshots_per_episode,
                          snapshot_every=self.snapshot_every, action_noise=self.action_noise,
                          max_depth=self.max_depth)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def config_from_dict(data: dict[str, Any], base: GeometryPretrainConfig | None = None) -> GeometryPretrainConfig:
    """Fields in `data` override `base` (default: tiny); an unknown key is an error naming it."""
    base = base or GeometryPretrainConfig.tiny()
    names = {f.name for f in dataclasses.fields(GeometryPretrainConfig)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"GeometryPretrainConfig: unknown keys {unknown}; known: {sorted(names)}")
    data = dict(data)
    if isinstance(data.get("loss"), dict):
        loss_names = {f.name for f in dataclasses.fields(LossWeights)}
        bad = sorted(set(data["loss"]) - loss_names)
        if bad:
            raise ValueError(f"GeometryPretrainConfig.loss: unknown keys {bad}; known: {sorted(loss_names)}")
        data["loss"] = dataclasses.replace(base.loss, **data["loss"])
    if isinstance(data.get("vggt"), dict):
        data["vggt"] = {**base.vggt, **data["vggt"]}
    return dataclasses.replace(base, **data)


def lr_factor(progress: float, warmup_frac: float) -> float:
    """Linear warm-up over the first `warmup_frac` of the run, then cosine to 0 at progress 1."""
    p = min(max(progress, 0.0), 1.0)
    if warmup_frac > 0 and p < warmup_frac:
        return max(p / warmup_frac, 1e-3)
    return 0.5 * (1.0 + math.cos(math.pi * (p - warmup_frac) / (1.0 - warmup_frac)))


def _optimizer(params: list[torch.nn.Parameter], cfg: GeometryPretrainConfig) -> torch.optim.AdamW:
    # No decay on norms, biases, tokens and embeddings-as-vectors: the usual ViT recipe.
    decay = [p for p in params if p.requires_grad and p.ndim >= 2]
    rest = [p for p in params if p.requires_grad and p.ndim < 2]
    return torch.optim.AdamW([{"params": decay, "weight_decay": cfg.weight_decay},
                              {"params": rest, "weight_decay": 0.0}], lr=cfg.lr)


def _fp32(tree):
    """Floating tensors of a (dict / tuple of) model output(s) cast to fp32."""
    if isinstance(tree, dict):
        return {k: _fp32(v) for k, v in tree.items()}
    if isinstance(tree, (tuple, list)):
        return type(tree)(_fp32(v) for v in tree)
    return tree.float() if torch.is_tensor(tree) and tree.is_floating_point() else tree


def train_geometry(model: VGGT, train: dict[str, np.ndarray], cfg: GeometryPretrainConfig,
                   progress: bool = True, head: ObjectHead | None = None) -> dict[str, Any]:
    """Optimise `model` (and the object `head`, if given, jointly: its gradients shape the
    aggregator's tokens) in place on render set `train`; returns the loss curve and run facts."""
    n = len(train["seeds"])
    rng = np.random.default_rng(cfg.seed)
    params = list(model.parameters()) + (list(head.parameters()) if head is not None else [])
    opt = _optimizer(params, cfg)
    patch = cfg.vggt_config.patch_size
    budget_s = cfg.time_budget_min * 60.0 if cfg.time_budget_min else None
    curve: list[dict[str, float]] = []
    acc: dict[str, float] = {}
    acc_n = 0
    model.train()
    if head is not None:
        head.train()
    start, cpu_start = time.perf_counter(), time.process_time()
    stopped_by, step, lr = "steps", 0, cfg.lr
    bar = tqdm(total=cfg.steps, desc="pretrain-geometry", disable=not progress, unit="step")
    try:
        for step in range(1, cfg.steps + 1):
            elapsed = time.perf_counter() - start
            if budget_s is not None and elapsed >= budget_s:
                stopped_by, step = "time_budget", step - 1
                break
            prog = max((step - 1) / cfg.steps, elapsed / budget_s if budget_s else 0.0)
            lr = cfg.lr * lr_factor(prog, cfg.warmup_frac)
            for g in opt.param_groups:
                g["lr"] = lr
            idx = rng.choice(n, size=cfg.batch_size, replace=n < cfg.batch_size)
            batch = make_batch(train, idx, cfg.max_depth)
            with torch.autocast(batch["images"].device.type, dtype=torch.bfloat16,
                                enabled=cfg.precision == "bf16"):
                if head is None:
                    pred = model(batch["images"])
                else:
                    pred, tokens = forward_with_tokens(model, batch["images"])
                    logits = head(tokens)
            pred = _fp32(pred)  # the losses (logs, exps of confidences) run in fp32
            losses = vggt_loss(pred, batch, cfg.loss)
            if head is not None:
                targets = object_targets(train, idx, patch, cfg.object_sigma, cfg.object_min_pixels)
                obj = object_loss(*_fp32(logits), targets)
                losses["object_centre"], losses["object_mask"] = obj["centre"], obj["mask"]
                obj_total = obj["centre"] + cfg.loss.object_mask * obj["mask"]
                losses["total"] = losses["total"] + cfg.loss.object * obj_total
            if not torch.isfinite(losses["total"]):
                raise FloatingPointError(f"pretrain-geometry: non-finite loss at step {step}: "
                                         f"{ {k: float(v) for k, v in losses.items()} }")
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            for k, v in losses.items():
                acc[k] = acc.get(k, 0.0) + float(v.detach())
            acc_n += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                row = {"step": step, "lr": lr, "seconds": round(time.perf_counter() - start, 3)}
                row.update({k: v / acc_n for k, v in acc.items()})
                curve.append(row)
                bar.set_postfix(loss=f"{row['total']:.3f}")
                acc, acc_n = {}, 0
            bar.update(1)
    finally:
        bar.close()
    seconds = time.perf_counter() - start
    if acc_n:  # the partial interval before a time-budget stop
        curve.append({"step": step, "lr": lr, "seconds": round(seconds, 3), **{k: v / acc_n for k, v in acc.items()}})
    model.eval()
    if head is not None:
        head.eval()
    # cpu_seconds (all threads of this process) tells a run's cost on a machine shared with others
    return {"steps": step, "stopped_by": stopped_by, "seconds": seconds,
            "cpu_seconds": time.process_time() - cpu_start,
            "steps_per_s": step / seconds if seconds > 0 else 0.0, "loss_curve": curve}


@dataclass
class GeometryPretrainResult:
    model: VGGT  # the trained model, in eval mode (the same weights as `out/model.safetensors`)
    metrics: dict[str, Any]  # what `out/metrics.json` holds
    object_head: ObjectHead | None = None  # `out/object_head.safetensors`; None when loss.object == 0


def pretrain_geometry(cfg: GeometryPretrainConfig, out: str | Path, progress: bool = True,
                      environment: str = DEFAULT_ENVIRONMENT) -> GeometryPretrainResult:
    """Render (or load cached) scenes of `environment`, train, evaluate on held-out seeds, write the
    checkpoint and metrics into `out`."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"pretrain-geometry --out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    (out / "pretrain_config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    t0 = time.perf_counter()
    train = load_or_render(cfg.render_spec("train"), out, "train", progress, environment)
    heldout = load_or_render(cfg.render_spec("heldout"), out, "heldout", progress, environment)
    render_s = time.perf_counter() - t0

    torch.manual_seed(cfg.seed)
    vcfg = cfg.vggt_config
    model = VGGT(vcfg)
    names = [str(n) for n in train["object_names"]]
    head = ObjectHead(vcfg.feature_dim, len(names)) if cfg.loss.object > 0 else None
    run = train_geometry(model, train, cfg, progress, head)
    weights = save_vggt(model, out)
    if head is not None:
        save_object_head(head, out, names, vcfg.patch_size, cfg.object_sigma)
    else:  # a head left by an earlier run in `out` would not match these weights
        for f in (HEAD_WEIGHTS, HEAD_CONFIG):
            (out / f).unlink(missing_ok=True)
    results = evaluate(model, train, heldout, cfg.max_depth, cfg.eval_batch_size)
    if head is not None:
        results["objects"] = evaluate_objects(model, head, train, heldout, cfg.primary_view, vcfg.patch_size,
                                              cfg.object_sigma, cfg.object_min_pixels, cfg.eval_batch_size)
    depth = results["depth"]
    metrics = {
        "checkpoint": str(out),
        "weights": str(weights),
        "parameters": sum(p.numel() for p in model.parameters()),
        "renders": {
            "train": len(train["seeds"]), "heldout": len(heldout["seeds"]),
            "train_seeds": [int(train["seeds"].min()), int(train["seeds"].max())],
            "heldout_seeds": [int(heldout["seeds"].min()), int(heldout["seeds"].max())],
            "cameras": list(cfg.cameras), "img_size": int(cfg.vggt["img_size"]), "seconds": render_s,
        },
        "train": run,
        "heldout": results,
        "ratios": {
            "abs_rel_model_over_per_image_mean": depth["model"]["abs_rel"] / depth["per_image_mean"]["abs_rel"],
            "abs_rel_model_over_train_mean": depth["model"]["abs_rel"] / depth["train_mean"]["abs_rel"],
            "rmse_model_over_per_image_mean": depth["model"]["rmse_m"] / depth["per_image_mean"]["rmse_m"],
        } if "model" in depth else {},
    }
    if head is not None:
        xy = results["objects"]["centre_xy_err_cm"]
        iou = results["objects"]["mask_soft_iou"]
        metrics["ratios"]["object_xy_err_model_over_train_mean"] = (
            xy["model"]["mean"] / xy["train_mean_xy"]["mean"] if xy["train_mean_xy"]["mean"] else None)
        logger.info("held-out object centre error %.2f cm (train-mean x/y baseline %.2f cm, %d objects); "
                    "patch-mask soft IoU %.3f (train-mean map %.3f)", xy["model"]["mean"],
                    xy["train_mean_xy"]["mean"], xy["model"]["count"], iou["model"]["mean"],
                    iou["train_mean_map"]["mean"])
    if cfg.png_samples and vcfg.enable_depth:
        metrics["png"] = str(write_depth_png(model, heldout, out / "depth_predictions.png",
                                             cfg.png_samples, cfg.max_depth))
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if "model" in depth:
        logger.info("held-out depth abs-rel %.4f (per-image mean baseline %.4f, train mean %.4f); checkpoint %s",
                    depth["model"]["abs_rel"], depth["per_image_mean"]["abs_rel"], depth["train_mean"]["abs_rel"], out)
    return GeometryPretrainResult(model=model, metrics=metrics, object_head=head)
