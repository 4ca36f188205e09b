"""How fast a training run finds its episodes again: indexing bags whose index is already cached
(the start of every `mix3d train`, `--resume` included), with rosbag2's metadata.yaml parsed by
libyaml (`bag_reader.load_metadata`, what ships) against PyYAML's pure-Python loader (what it
replaced), in the same run, alternating, on the same bags. Prints one JSON object.

    python benchmarks/bench_bag_index.py --data runs/demos_v13d --bags 300
    python benchmarks/bench_bag_index.py            # synthetic bags written to a temp dir

Both loaders must parse every bag's metadata to the same value, or the run fails.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

import yaml


def _index_all(bags: list[Path], cameras: tuple[str, ...]) -> float:
    from mix3d_core.data.dataset import DatasetConfig
    from mix3d_core.data.episode_index import build_index

    tol = DatasetConfig().tolerance_ns
    t0 = time.perf_counter()
    for bag in bags:
        build_index(bag, cameras, tol)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", nargs="*", default=[], help="bag folders (default: synthetic bags)")
    ap.add_argument("--bags", type=int, default=200, help="bags to index (the first N found)")
    ap.add_argument("--repeats", type=int, default=3, help="timed passes per loader, alternating")
    ap.add_argument("--out", help="also write the JSON here")
    ap.add_argument("--note", default="", help="free text stored in the results file")
    args = ap.parse_args(argv)

    from mix3d_core import contract
    from mix3d_core.data import bag_reader, synthetic
    from mix3d_core.data.dataset import dataset_cameras, find_bags

    if bag_reader._YAML_LOADER is yaml.SafeLoader:
        print("PyYAML here has no libyaml (yaml.CSafeLoader): nothing to compare", file=sys.stderr)
        return 2
    tmp = None
    if args.data:
        bags = find_bags(args.data)[:args.bags]
    else:
        tmp = tempfile.TemporaryDirectory(prefix="bench_bag_index_")
        bags = [synthetic.write_episode(tmp.name, f"ep{i:04d}", steps=4, cameras=contract.DEFAULT_CAMERAS)
                for i in range(args.bags)]
    if not bags:
        print(f"no bags under {args.data}", file=sys.stderr)
        return 2
    cameras = dataset_cameras(bags)
    for bag in bags:  # the parsed metadata is the same under both loaders
        text = (bag / "metadata.yaml").read_text()
        if yaml.load(text, Loader=yaml.CSafeLoader) != yaml.safe_load(text):  # noqa: S506
            print(f"{bag}: libyaml and PyYAML parse its metadata differently", file=sys.stderr)
            return 1
    _index_all(bags, cameras)  # warm the index caches and the page cache
    times = {"libyaml": [], "pure_python": []}
    shipped = bag_reader._YAML_LOADER
    try:
        for _ in range(args.repeats):
            for name, loader in (("pure_python", yaml.SafeLoader), ("libyaml", shipped)):
                bag_reader._YAML_LOADER = loader
                times[name].append(_index_all(bags, cameras))
    finally:
        bag_reader._YAML_LOADER = shipped
    best = {k: min(v) for k, v in times.items()}
    out = {
        "benchmark": "bag_index",
        "date": time.strftime("%Y-%m-%d"),
        "command": "python " + shlex.join(["benchmarks/bench_bag_index.py", *(argv if argv is not None else sys.argv[1:])]),
        "note": args.note,
        "data": args.data or "synthetic (4 steps, 2 views)",
        "bags": len(bags),
        "repeats": args.repeats,
        "bags_per_s": {k: round(len(bags) / t, 1) for k, t in best.items()},
        "baseline": "pure_python",
        "speedup": round(best["pure_python"] / best["libyaml"], 2),
        "seconds_per_pass": {k: [round(t, 3) for t in v] for k, v in times.items()},
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
