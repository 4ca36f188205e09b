"""The `mix3d` command: one sub-command ("verb") per job.

Verbs are registered lazily: each entry names a module with a ``register(subparsers)`` function,
so `mix3d --help` stays fast and heavy imports (torch, mujoco) happen only for the verb that runs.
Verbs that need ROS come from the ``mix3d.verbs`` entry-point group (installed by mix3d_ros), so
this package never imports rclpy.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
from importlib.metadata import entry_points

# verb -> "module:function"; each later feature adds its line.
CORE_VERBS: dict[str, str] = {
    "info": "mix3d_core.cli.info:register",
    "bag-info": "mix3d_core.cli.bag_info:register",
    "export-lerobot": "mix3d_core.cli.export_lerobot:register",
    "import-lerobot": "mix3d_core.cli.import_lerobot:register",
    "train": "mix3d_core.cli.train:register",
    "cache-features": "mix3d_core.cli.cache_features:register",
    "collect": "mix3d_core.cli.collect:register",
    "eval": "mix3d_core.cli.eval:register",
    "pretrain-geometry": "mix3d_core.cli.pretrain_geometry:register",
    "pretrain-mllm": "mix3d_core.cli.pretrain_mllm:register",
}


def _load(target: str):
    module, _, func = target.partition(":")
    return getattr(importlib.import_module(module), func)


def _registrars() -> dict[str, str]:
    verbs = dict(CORE_VERBS)
    for ep in entry_points(group="mix3d.verbs"):
        verbs.setdefault(ep.name, ep.value)
    return verbs


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mix3d",
        description="mix3d: a ROS 2 Jazzy policy stack for VLA models with the 3D-Mix module.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for name, target in sorted(_registrars().items()):
        try:
            _load(target)(sub)
        except ImportError as exc:  # a verb whose optional dependency is missing
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(func=lambda args, exc=exc: _unavailable(exc))
    return parser


def _unavailable(exc: Exception) -> int:
    print(f"mix3d: this verb is unavailable here: {exc}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
