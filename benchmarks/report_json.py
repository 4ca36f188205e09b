"""The one way a benchmark hands back its result: one JSON object on stdout, and the same text in
`--out` when given (results files under benchmarks/ are written by this, never by hand)."""
from __future__ import annotations

import json
from pathlib import Path


def emit(report: dict, out: str | None) -> None:
    text = json.dumps(report, indent=1)
    print(text)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(text + "\n")
