"""`mix3d pretrain-mllm`: ground the tiny MLLM in sim scenes (where is the object to pick / the target)."""
from __future__ import annotations

from .pretrain_common import LOOP_FLAGS, add_loop_arguments, add_run_arguments, flag_values, start_run

_PROG = "mix3d pretrain-mllm"
# flag attribute -> GroundingPretrainConfig field
_FLAGS = {"scenes": "scenes", **LOOP_FLAGS, "image_size": "image_size", "mllm_view_size": "mllm_view_size"}


def register(sub) -> None:
    p = sub.add_parser(
        "pretrain-mllm", help="ground the tiny MLLM in sim scenes before policy training (stand-in for "
                              "a pretrained Qwen3-VL)",
        description="Renders seeded sim scenes (the policy's two views at its image size; the scripted "
                    "expert stepped with noise so the arm and wrist view vary), trains the tiny Qwen3-VL "
                    "with a last-token head to regress the world x/y of the object to pick and of the "
                    "target, reports the held-out error against the train-mean baseline, and saves the "
                    "MLLM (no head) to --out. Use it with `mix3d train --set policy.mllm.model_dir=OUT`.")
    p.add_argument("--out", required=True, help="output directory (MLLM, metrics.json, scene cache)")
    p.add_argument("--scenes", type=int, help="training scene instants (default 2400)")
    add_loop_arguments(p, heldout_help="held-out scenes (default 240)", batch_default=32,
                       seed_help="batch-order seed (default 0)")
    p.add_argument("--image-size", type=int, help="the policy's image size (default 224)")
    p.add_argument("--mllm-view-size", type=int, metavar="PX",
                   help="side the MLLM's image processor resizes each view to, a multiple of 32 (default: "
                        "the tiny preset's limit of 224 px = 49 visual tokens per 224 px view). Saved with "
                        "the MLLM, so policies trained from it resize the same way")
    p.add_argument("--workers", type=int, default=1,
                   help="processes that render the scenes (default 1; the scenes are the same for any count)")
    add_run_arguments(p)
    p.set_defaults(func=run)


def _build(args):
    from mix3d_core.pretrain.grounding import GroundingPretrainConfig

    if args.workers < 1:
        raise ValueError(f"--workers must be >= 1, got {args.workers}")
    return GroundingPretrainConfig(**flag_values(args, _FLAGS))


def run(args) -> int:
    started = start_run(_PROG, args, _build)
    if started is None:
        return 2
    cfg, out = started
    from mix3d_core.pretrain.grounding import pretrain_grounding

    m = pretrain_grounding(cfg, out, progress=not args.quiet, workers=args.workers, environment=args.env)
    a, b = m["heldout"]["after"], m["heldout"]["before"]
    print(f"held-out x/y error: source {a['model']['source_cm']:.1f} cm, target {a['model']['target_cm']:.1f} cm "
          f"(train-mean baseline {a['train_mean']['source_cm']:.1f} / {a['train_mean']['target_cm']:.1f} cm; "
          f"untrained {b['model']['source_cm']:.1f} / {b['model']['target_cm']:.1f} cm); "
          f"{m['train']['steps']} steps ({m['train']['stopped_by']})")
    print(f"MLLM: {out} (mix3d train --set policy.mllm.model_dir={out}); metrics: {out / 'metrics.json'}")
    return 0


__all__ = ["register", "run"]
