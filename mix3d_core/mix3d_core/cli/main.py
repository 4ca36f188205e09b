"""The `mix3d` command: one sub-command ("verb") per job.

Verbs are registered lazily: each entry names a module with a ``register(subparsers)`` function,
so `mix3d --help` stays fast and heavy imports (torch, mujoco) happen only for the verb that runs.
Verbs that need ROS come from the ``mix3d.verbs`` entry-point group (installed by mix3d_ros), so
this package never imports rclpy.

Exit status (the same for every verb, and for the mix3d_ros node executables through
`run_guarded`): 0 success; 2 bad input (a missing or unreadable file, a truncated
model.safetensors, invalid JSON/YAML, an unknown config field, a bad fusion name or value): one
line on stderr, the traceback only with --debug; 1 an unexpected error (a bug: the traceback is
printed); 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
import traceback
from collections.abc import Callable
from importlib.metadata import entry_points

EXIT_BAD_INPUT = 2  # argparse's own status for bad arguments: one code for every bad input
EXIT_HELP = """exit status: 0 success; 2 bad input (missing or corrupt file, invalid JSON/YAML, unknown
config field, bad value): one line on stderr, the traceback with --debug; 1 unexpected error
(a bug; traceback printed); 130 interrupted."""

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
    "set-sampling": "mix3d_core.cli.set_sampling:register",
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
        epilog=EXIT_HELP, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument("--debug", action="store_true", help="print the traceback of a bad-input error")
    sub = parser.add_subparsers(dest="verb", metavar="VERB")
    for name, target in sorted(_registrars().items()):
        try:
            _load(target)(sub)
        except ImportError as exc:  # a verb whose optional dependency is missing
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(func=lambda args, exc=exc: _unavailable(exc))
    # `mix3d train ... --debug` works too: SUPPRESS keeps the verb's parser from resetting a
    # --debug given before the verb
    for p in sub.choices.values():
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    return parser


def _unavailable(exc: Exception) -> int:
    print(f"mix3d: this verb is unavailable here: {exc}", file=sys.stderr)
    return 2


def bad_input_types() -> tuple[type[BaseException], ...]:
    """Exception types that mean bad input rather than a bug. Library types are taken only from
    modules already imported (an exception of theirs can only come from an imported module), so
    classifying an error never imports torch or rclpy."""
    types: list[type[BaseException]] = [OSError, ValueError, EOFError]  # files; values, JSON, configs
    for module, name in (("yaml", "YAMLError"), ("safetensors", "SafetensorError"),
                         ("mix3d_core.data.bag_reader", "BagError"),
                         ("mix3d_core.data.mcap_scan", "McapFileError")):
        t = getattr(sys.modules.get(module), name, None)
        if isinstance(t, type):
            types.append(t)
    return tuple(types)


def one_line(exc: BaseException) -> str:
    """The error as one line: some libraries' messages span several lines."""
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def run_guarded(prog: str, fn: Callable[[], int | None], debug: bool | None = None) -> int:
    """Run an entry point; bad input ends as one line on stderr and EXIT_BAD_INPUT (with the
    traceback only when `debug`, default: $MIX3D_DEBUG), a bug keeps its traceback (exit 1)."""
    debug = bool(os.environ.get("MIX3D_DEBUG")) if debug is None else debug
    try:
        return int(fn() or 0)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:  # raise SystemExit("message"): a verb's own bad-input exit
        if isinstance(exc.code, str):
            print(exc.code if exc.code.startswith(prog) else f"{prog}: {exc.code}", file=sys.stderr)
            return EXIT_BAD_INPUT
        raise
    except Exception as exc:  # noqa: BLE001 - classified below; a bug is re-raised
        if not isinstance(exc, bad_input_types()):
            raise
        if debug:
            traceback.print_exc()
        print(f"{prog}: {one_line(exc)}", file=sys.stderr, flush=True)
        return EXIT_BAD_INPUT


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
    return run_guarded(f"mix3d {args.verb}", lambda: args.func(args), debug=args.debug or None)


if __name__ == "__main__":
    sys.exit(main())
