"""`mix3d set-sampling CKPT`: a checkpoint's default flow-sampling settings (noise scale, denoising
steps) and open-loop execution (actions run per chunk), which `mix3d eval`, `mix3d demo` and the
policy nodes use unless told otherwise.

They are inference settings, not weights: tune them on validation seeds (`mix3d eval --noise-scale
S --execute-steps K --seed-base <not the held-out base>`), then write the best cell here, so every
path that loads the checkpoint samples and re-plans the way it was measured.
"""
from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("set-sampling", help="set a checkpoint's default flow-noise scale / denoising steps / executed steps",
                       description="Set " + __doc__.split("\n\n")[0].partition(": ")[2])
    p.add_argument("ckpt", help="policy checkpoint directory (VLAPolicy.save_pretrained)")
    p.add_argument("--noise-scale", type=float, default=None,
                   help="std of the noise sampling starts from: 1 = the training prior, 0 = one "
                        "deterministic chunk per observation")
    p.add_argument("--num-steps", type=int, default=None, help="Euler denoising steps")
    p.add_argument("--execute-steps", type=int, default=None,
                   help="open-loop k: actions of each T-action chunk executed before re-planning "
                        "(1..T; a checkpoint without it uses T // 2)")
    p.set_defaults(func=run)


def _check_weights(ckpt: str) -> None:
    """The checkpoint's weight files open (their safetensors headers cover the files): settings
    written into a checkpoint whose weights are corrupt would pass for a working one. Reads the
    headers only, not the tensors."""
    from pathlib import Path

    from safetensors import safe_open

    from mix3d_core.policy.checkpoint import MLLM_DIR, WEIGHTS_FILE

    root = Path(ckpt)
    mllm = sorted((root / MLLM_DIR).glob("*.safetensors"))  # one file, or a large MLLM's shards
    if not (root / WEIGHTS_FILE).is_file() or not mllm:
        raise ValueError(f"checkpoint '{ckpt}' lacks {WEIGHTS_FILE} or {MLLM_DIR}/*.safetensors")
    for path in (root / WEIGHTS_FILE, *mllm):
        try:
            with safe_open(str(path), framework="pt") as f:
                f.keys()
        except Exception as exc:  # safetensors raises its own error types for corrupt files
            raise ValueError(f"cannot read '{path}': {exc}") from exc


def run(args) -> int:
    from mix3d_core.policy.checkpoint import set_sampling

    _check_weights(args.ckpt)
    for name, (old, new) in set_sampling(args.ckpt, num_steps=args.num_steps, noise_scale=args.noise_scale,
                                           execute_steps=args.execute_steps).items():
        print(f"{args.ckpt}: expert.{name} {old} -> {new}")
    return 0
