"""`mix3d info`: versions of the stack and its key dependencies (a quick install check)."""
from __future__ import annotations

import importlib
import platform


def register(sub) -> None:
    p = sub.add_parser("info", help="print versions of mix3d and its dependencies")
    p.set_defaults(func=run)


def run(args) -> int:
    import mix3d_core

    print(f"mix3d_core {mix3d_core.__version__} on Python {platform.python_version()}")
    for name in ("torch", "transformers", "safetensors", "numpy", "mujoco", "cv2", "rosbags", "mcap"):
        try:
            mod = importlib.import_module(name)
            print(f"  {name:13s} {getattr(mod, '__version__', '?')}")
        except ImportError as exc:
            print(f"  {name:13s} missing ({exc})")
    return 0
