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
`object_lift.safetensors` + `object_lift.json` (the head's soft-argmax -> world position per object,
fitted on the training renders after training: `object_lift_fit`, read by PolicyConfig.geo_objects_lift),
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

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from mix3d_core.envs import DEFAULT_ENVIRONMENT
from mix3d_core.models.vggt import VGGT, save_vggt
from mix3d_core.models.vggt.object_lift import LIFT_CONFIG, LIFT_WEIGHTS, save_object_lift
from mix3d_core.train.optim import build_adamw

from .geometry_config import GeometryPretrainConfig
from .geometry_data import load_or_render, make_batch
from .geometry_eval import evaluate, evaluate_objects, write_depth_png
from .geometry_losses import vggt_loss
from .object_lift_fit import fit_lift
from .object_targets import (HEAD_CONFIG, HEAD_WEIGHTS, ObjectHead, forward_with_tokens, load_object_head,
                             object_loss, object_targets, save_object_head)
from .schedule import StepBudget

logger = logging.getLogger(__name__)

__all__ = ["GeometryPretrainConfig", "GeometryPretrainResult", "fit_lift_for_checkpoint", "pretrain_geometry",
           "refit_lift", "train_geometry"]


def _fp32(tree):
    """Floating tensors of a (dict / tuple of) model output(s) cast to fp32."""
    if isinstance(tree, dict):
        return {k: _fp32(v) for k, v in tree.items()}
    if isinstance(tree, (tuple, list)):
        return type(tree)(_fp32(v) for v in tree)
    return tree.float() if torch.is_tensor(tree) and tree.is_floating_point() else tree


def _curve_row(step: int, lr: float, seconds: float, acc: dict[str, tuple[float, int]]) -> dict[str, float]:
    """One loss-curve entry: each loss averaged over the steps of the interval that computed it
    (`total` mixes dense and token-only steps when dense_every > 1)."""
    row = {"step": step, "lr": lr, "seconds": round(seconds, 3)}
    row.update({k: total / count for k, (total, count) in acc.items()})
    return row


def train_geometry(model: VGGT, train: dict[str, np.ndarray], cfg: GeometryPretrainConfig,
                   progress: bool = True, head: ObjectHead | None = None) -> dict[str, Any]:
    """Optimise `model` (and the object `head`, if given, jointly: its gradients shape the
    aggregator's tokens) in place on render set `train`; returns the loss curve and run facts."""
    n = len(train["seeds"])
    rng = np.random.default_rng(cfg.seed)
    params = list(model.parameters()) + (list(head.parameters()) if head is not None else [])
    # one group; norms, biases, tokens and embeddings-as-vectors are not decayed (the ViT recipe)
    opt = build_adamw([("geometry", [p for p in params if p.requires_grad], cfg.lr)],
                      weight_decay=cfg.weight_decay, betas=(0.9, 0.999), eps=1e-8)
    patch = cfg.vggt_config.patch_size
    curve: list[dict[str, float]] = []
    acc: dict[str, float] = {}
    acc_n = 0
    model.train()
    if head is not None:
        head.train()
    cpu_start = time.process_time()
    budget = StepBudget(opt, steps=cfg.steps, warmup_frac=cfg.warmup_frac,
                        budget_s=cfg.time_budget_min * 60.0 if cfg.time_budget_min else None)
    stopped_by, step, lr = "steps", 0, cfg.lr
    bar = tqdm(total=cfg.steps, desc="pretrain-geometry", disable=not progress, unit="step")
    try:
        for step in range(1, cfg.steps + 1):
            factor = budget.begin_step(step)
            if factor is None:
                stopped_by, step = "time_budget", step - 1
                break
            lr = cfg.lr * factor
            idx = rng.choice(n, size=cfg.batch_size, replace=n < cfg.batch_size)
            batch = make_batch(train, idx, cfg.max_depth)
            dense = (step - 1) % cfg.dense_every == 0  # step 1 is dense, then every dense_every-th
            with torch.autocast(batch["images"].device.type, dtype=torch.bfloat16,
                                enabled=cfg.precision == "bf16"):
                if head is None:
                    pred = model(batch["images"], dense=dense)
                else:
                    pred, tokens = forward_with_tokens(model, batch["images"], dense=dense)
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
            for k, v in losses.items():  # per-loss counts: depth / point exist on dense steps only
                total, count = acc.get(k, (0.0, 0))
                acc[k] = (total + float(v.detach()), count + 1)
            acc_n += 1
            if step % cfg.log_every == 0 or step == cfg.steps:
                curve.append(_curve_row(step, lr, budget.elapsed(), acc))
                bar.set_postfix(loss=f"{curve[-1]['total']:.3f}")
                acc, acc_n = {}, 0
            bar.update(1)
    finally:
        bar.close()
    seconds = budget.elapsed()
    if acc_n:  # the partial interval before a time-budget stop
        curve.append(_curve_row(step, lr, seconds, acc))
    model.eval()
    if head is not None:
        head.eval()
    # cpu_seconds (all threads of this process) tells a run's cost on a machine shared with others
    return {"steps": step, "stopped_by": stopped_by, "seconds": seconds,
            "cpu_seconds": time.process_time() - cpu_start,
            "steps_per_s": step / seconds if seconds > 0 else 0.0, "loss_curve": curve}


def _initialise(model: VGGT, head: ObjectHead | None, source: Path, names: list[str]) -> None:
    """Load `source`'s VGGT weights (and its object head, when both have one) into `model` /
    `head` in place; a checkpoint of another architecture or object list is an error naming it."""
    from mix3d_core.models.vggt import load_vggt

    loaded = load_vggt(source)  # FileNotFoundError / ValueError name the missing or bad file
    if loaded.config != model.config:
        raise ValueError(f"init_from {source}: its VGGT config differs from this run's "
                         f"({loaded.config} vs {model.config})")
    model.load_state_dict(loaded.state_dict(), strict=True)
    with_head = head is not None and (source / HEAD_WEIGHTS).is_file()
    if with_head:
        src_head, meta = load_object_head(source)
        if [str(n) for n in meta["object_names"]] != names:
            raise ValueError(f"init_from {source}: object head for {meta['object_names']}, this run has {names}")
        head.load_state_dict(src_head.state_dict(), strict=True)
    logger.info("initialised from %s%s", source, " (with its object head)" if with_head else "")


def _save_lift(lift, metrics: dict[str, Any], train, out: Path) -> None:
    xy = metrics["xy_err_cm"]
    save_object_lift(lift, out, [str(n) for n in train["object_names"]],
                     {"mean": xy["model"]["mean"], **xy["model"]["by_object"]})
    logger.info("object lift: held-out x/y error %s cm (train-mean baseline %s cm) over %d objects in view",
                _fmt(xy["model"]["mean"]), _fmt(xy["train_mean_xy"]["mean"]), metrics["heldout_objects_in_view"])


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


def refit_lift(out: str | Path, progress: bool = True,
               environment: str = DEFAULT_ENVIRONMENT) -> tuple[Any, dict[str, Any], GeometryPretrainConfig, dict]:
    """The object lift of the finished pretrain-geometry checkpoint `out`, fitted from its own
    config and render caches (rendered again only if a cache is gone), without training and
    without writing anything: (lift, its metrics, the checkpoint's config, the training renders)."""
    from mix3d_core.models.vggt import load_vggt

    out = Path(out)
    cfg_file = out / "pretrain_config.json"
    if not cfg_file.is_file() or not (out / HEAD_WEIGHTS).is_file():
        raise FileNotFoundError(f"{out} is not a pretrain-geometry checkpoint with an object head "
                                f"(needs pretrain_config.json and {HEAD_WEIGHTS})")
    cfg = GeometryPretrainConfig.from_dict(json.loads(cfg_file.read_text()), base=GeometryPretrainConfig.tiny())
    train = load_or_render(cfg.render_spec("train"), out, "train", progress, environment)
    heldout = load_or_render(cfg.render_spec("heldout"), out, "heldout", progress, environment)
    model = load_vggt(out)  # with its heads: forward_with_tokens runs VGGT.forward (dense heads off)
    head, _ = load_object_head(out)
    lift, metrics = fit_lift(model, head, train, heldout, cfg.primary_view, cfg.vggt_config.patch_size,
                             cfg.object_min_pixels, cfg.eval_batch_size)
    return lift, metrics, cfg, train


def fit_lift_for_checkpoint(out: str | Path, progress: bool = True,
                            environment: str = DEFAULT_ENVIRONMENT) -> dict[str, Any]:
    """`refit_lift`, then save the lift into `out` and record it in `metrics.json`; returns the
    lift's metrics (`pretrain-geometry --lift-only`)."""
    out = Path(out)
    lift, lift_metrics, _, train = refit_lift(out, progress, environment)
    _save_lift(lift, lift_metrics, train, out)
    metrics_file = out / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.is_file() else {}
    metrics.setdefault("heldout", {})["object_lift"] = lift_metrics
    metrics_file.write_text(json.dumps(metrics, indent=2) + "\n")
    return lift_metrics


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
    if cfg.init_from is not None:
        _initialise(model, head, Path(cfg.init_from), names)
    run = train_geometry(model, train, cfg, progress, head)
    weights = save_vggt(model, out)
    if head is not None:
        save_object_head(head, out, names, vcfg.patch_size, cfg.object_sigma)
    else:  # a head (and its lift) left by an earlier run in `out` would not match these weights
        for f in (HEAD_WEIGHTS, HEAD_CONFIG, LIFT_WEIGHTS, LIFT_CONFIG):
            (out / f).unlink(missing_ok=True)
    results = evaluate(model, train, heldout, cfg.max_depth, cfg.eval_batch_size)
    if head is not None:
        results["objects"] = evaluate_objects(model, head, train, heldout, cfg.primary_view, vcfg.patch_size,
                                              cfg.object_sigma, cfg.object_min_pixels, cfg.eval_batch_size)
        lift, results["object_lift"] = fit_lift(model, head, train, heldout, cfg.primary_view, vcfg.patch_size,
                                                cfg.object_min_pixels, cfg.eval_batch_size)
        _save_lift(lift, results["object_lift"], train, out)
    depth = results["depth"]
    metrics = {
        "checkpoint": str(out),
        "weights": str(weights),
        "parameters": sum(p.numel() for p in model.parameters()),
        "renders": {
            "train": len(train["seeds"]), "heldout": len(heldout["seeds"]),
            "train_seeds": [int(train["seeds"].min()), int(train["seeds"].max())],
            "heldout_seeds": [int(heldout["seeds"].min()), int(heldout["seeds"].max())],
            "cameras": list(cfg.cameras), "img_size": cfg.vggt.img_size, "seconds": render_s,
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
