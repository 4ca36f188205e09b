"""What a node or a launcher needs from a checkpoint before it loads one: fields of its
config.json, read as JSON (no torch import, which a node's own model load times and reports)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def config_value(checkpoint: str, key: str) -> Any:
    """``config.json[key]`` of a checkpoint directory; ValueError naming the file when it is
    unreadable or has no such field."""
    path = Path(checkpoint) / "config.json"
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read the policy config {path}: {exc}") from exc
    if not isinstance(raw, dict) or key not in raw:
        raise ValueError(f"{path} has no '{key}'")
    return raw[key]
