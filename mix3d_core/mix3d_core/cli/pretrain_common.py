"""What the two pretraining verbs (`pretrain-geometry`, `pretrain-mllm`) share: the loop flags,
the run-environment flags and the start of a run (config, output directory, torch threads)."""
from __future__ import annotations

import sys
from pathlib import Path

from mix3d_core.envs import DEFAULT_ENVIRONMENT

# flag attribute -> config field, for the flags both configs have
LOOP_FLAGS = {"heldout": "heldout", "steps": "steps", "batch_size": "batch_size", "lr": "lr",
              "time_budget": "time_budget_min", "seed": "seed"}


def add_loop_arguments(p, *, heldout_help: str, batch_default: int, seed_help: str) -> None:
    """--heldout, --steps, --batch-size, --lr, --time-budget, --seed: unset flags keep the config's
    defaults (the help texts quote them; the config is not imported: registering a verb must not
    load torch)."""
    p.add_argument("--heldout", type=int, help=heldout_help)
    p.add_argument("--steps", type=int, help="optimizer steps (default 1500)")
    p.add_argument("--batch-size", type=int, help=f"scenes per step (default {batch_default})")
    p.add_argument("--lr", type=float, help="peak AdamW learning rate (default 1e-3)")
    p.add_argument("--time-budget", type=float, metavar="MINUTES",
                   help="stop training after this much wall time; the LR schedule follows the budget")
    p.add_argument("--seed", type=int, help=seed_help)


def add_run_arguments(p) -> None:
    """--threads, --quiet, --env (the environment the scenes come from)."""
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--env", default=DEFAULT_ENVIRONMENT,
                   help="environment the scenes come from (a `mix3d.environments` entry point; default 'mujoco')")


def flag_values(args, flags: dict[str, str]) -> dict:
    """{config field: value} of the flags in `flags` that were given."""
    return {key: getattr(args, flag) for flag, key in flags.items() if getattr(args, flag) is not None}


def start_run(prog: str, args, build) -> tuple[object, Path] | None:
    """Shared start of the pretraining verbs: (config from `build(args)`, output dir), with torch's
    thread count set; None after printing why the arguments are rejected (nothing is written)."""
    try:
        if args.threads is not None and args.threads <= 0:
            raise ValueError(f"--threads must be > 0, got {args.threads}")
        cfg = build(args)
    except (TypeError, ValueError) as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return None
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        print(f"{prog}: --out {out} exists and is not a directory", file=sys.stderr)
        return None
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    return cfg, out


__all__ = ["LOOP_FLAGS", "add_loop_arguments", "add_run_arguments", "flag_values", "start_run"]
