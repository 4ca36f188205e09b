"""How many episodes of a recovery-demo collection the expert finished, per task, read from each
bag's metadata.yaml (`mix3d collect` records success, steps and the kick or driver settings there).

    python benchmarks/collection_yield.py runs/demos_v13d runs/demos_v13d_failed --out FILE

Several folders count as one collection (a training run may have had its failures moved aside).
"""
from __future__ import annotations

import argparse
import datetime
import statistics
import sys
from collections import defaultdict
from pathlib import Path

from mix3d_core.data.bag_reader import read_custom_data

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_json import emit  # noqa: E402


def bag_meta(bag: Path) -> dict[str, str]:
    """The `mix3d.` entries of a bag's custom_data, without the prefix."""
    return {k.removeprefix("mix3d."): v for k, v in read_custom_data(bag).items() if k.startswith("mix3d.")}


def summarize(folders: list[Path]) -> dict:
    rows = [bag_meta(b) for f in folders for b in sorted(f.iterdir()) if (b / "metadata.yaml").is_file()]
    if not rows:
        raise SystemExit(f"no bags (folders with metadata.yaml) under {[str(f) for f in folders]}")
    by_task: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        by_task[r.get("task", "?")].append(r)

    def counts(rs: list[dict]) -> dict:
        ok = sum(r.get("success") == "true" for r in rs)
        driven = [int(r["driver_steps"]) for r in rs if "driver_steps" in r]
        kicked = [int(r["perturb_kicked_steps"]) for r in rs if "perturb_kicked_steps" in r]
        out = {"episodes": len(rs), "successes": ok, "success_rate": round(ok / len(rs), 4)}
        if driven:
            out["median_driver_steps"] = statistics.median(driven)
        if kicked:
            out["median_kicked_steps"] = statistics.median(kicked)
        return out

    settings = sorted({tuple(sorted((k, v) for k, v in r.items() if k.startswith(("driver_policy", "driver_prob",
                                                                                    "perturb_prob", "perturb_radius"))))
                       for r in rows})
    return {"all": counts(rows), "tasks": {t: counts(rs) for t, rs in sorted(by_task.items())},
            "settings": [dict(s) for s in settings]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", type=Path, help="bag folders of one collection")
    p.add_argument("--out", default=None)
    p.add_argument("--note", default="")
    args = p.parse_args(argv)
    emit({"benchmark": "collection_yield", "date": datetime.date.today().isoformat(),
          "folders": [str(f) for f in args.folders], **summarize(args.folders), "note": args.note,
          "command": " ".join(["python benchmarks/collection_yield.py", *(argv if argv is not None else sys.argv[1:])])},
         args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
