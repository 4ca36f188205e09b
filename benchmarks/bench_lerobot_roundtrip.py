"""LeRobot round trip: our `export-lerobot`, then LeRobot's own loader and writer, then our
`import-lerobot` gives the same episodes (states and actions exactly, images within video loss).

Needs the `lerobot` package, which mix3d does not depend on: run it in an environment of its own,
e.g. `python -m venv /tmp/lr && /tmp/lr/bin/pip install lerobot==0.4.4 -e mix3d_core` then
`/tmp/lr/bin/python benchmarks/bench_lerobot_roundtrip.py --out results.json`. Without LeRobot it
exits with status 2 and says so (the schema test, tests/core/data/test_lerobot_schema.py, checks
the export's metadata field by field without it).

Steps: synthetic episodes (or --bags) -> export -> `LeRobotDataset(root=...)` reads every frame ->
`LeRobotDataset.create(...)` + `add_frame`/`save_episode` writes them again as LeRobot would ->
`import_lerobot` -> compared with the source bags episode by episode.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_json import emit  # noqa: E402

from mix3d_core.data import BagDataset, DatasetConfig, synthetic  # noqa: E402
from mix3d_core.data.lerobot import export_lerobot, import_lerobot  # noqa: E402

_DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else float(10 * np.log10(255.0 ** 2 / mse))


def rewrite_with_lerobot(src_root: Path, dst_root: Path) -> dict:
    """Every frame through LeRobot's loader, written again by LeRobot's writer."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = LeRobotDataset(repo_id="mix3d/export", root=src_root)
    features = {k: {kk: vv for kk, vv in f.items() if kk != "info"} for k, f in src.meta.features.items()
                if k not in _DEFAULT_FEATURES}
    dst = LeRobotDataset.create(repo_id="mix3d/rewritten", fps=src.meta.fps, features=features, root=dst_root,
                                robot_type=src.meta.robot_type, use_videos=True)
    current, n = None, 0
    for i in range(len(src)):
        item = src[i]
        ep = int(item["episode_index"])
        if current is not None and ep != current:
            dst.save_episode()
        current = ep
        frame = {"task": item["task"]}
        for k, f in features.items():
            v = item[k].numpy()
            if f["dtype"] in ("video", "image"):
                v = np.round(np.transpose(v, (1, 2, 0)) * 255).clip(0, 255).astype(np.uint8)  # [H, W, 3]
            frame[k] = v
        dst.add_frame(frame)
        n += 1
    dst.save_episode()
    if hasattr(dst, "finalize"):
        dst.finalize()
    return {"frames_read": n, "episodes": src.meta.total_episodes}


def compare(a_bags: Path, b_bags: Path, cams: tuple[str, ...]) -> dict:
    cfg = DatasetConfig(camera_names=cams, image_size=(1, 1), chunk_len=1, cache_index=False)
    a, b = BagDataset(a_bags, cfg), BagDataset(b_bags, cfg)
    if len(a.episodes) != len(b.episodes):
        return {"same_episodes": False, "episodes": [len(a.episodes), len(b.episodes)]}
    worst_psnr, max_action, max_state = float("inf"), 0.0, 0.0
    for e, (ea, eb) in enumerate(zip(a.episodes, b.episodes)):
        if len(ea) != len(eb) or ea.instruction != eb.instruction:
            return {"same_episodes": False, "episode": e, "lengths": [len(ea), len(eb)]}
        max_action = max(max_action, float(np.abs(ea.actions - eb.actions).max()))
        max_state = max(max_state, float(np.abs(ea.state - eb.state).max()))
        for v in range(len(cams)):
            for t in range(len(ea)):
                worst_psnr = min(worst_psnr, psnr(a.frame(e, v, t, resize=False), b.frame(e, v, t, resize=False)))
    return {"same_episodes": True, "episodes": len(a.episodes), "frames": len(a),
            "max_action_abs_diff": max_action, "max_state_abs_diff": max_state, "min_image_psnr_db": worst_psnr}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bags", default=None, help="folder of episode bags (default: 3 synthetic episodes)")
    p.add_argument("--cameras", default="primary,wrist")
    p.add_argument("--out", default=None, help="also write the JSON here")
    p.add_argument("--note", default="")
    args = p.parse_args(argv)
    try:
        import lerobot
    except ImportError:
        print("bench_lerobot_roundtrip: needs the lerobot package (pip install lerobot==0.4.4 in an "
              "environment of its own; see this file's docstring)", file=sys.stderr)
        return 2
    cams = tuple(c for c in args.cameras.split(",") if c)
    work = Path(tempfile.mkdtemp(prefix="mix3d_lr_"))
    try:
        bags = Path(args.bags) if args.bags else work / "bags"
        if not args.bags:
            for i in range(3):
                synthetic.write_episode(bags, f"ep_{i}", steps=5 + i, hw=(48, 64), instruction=f"task {i}")
        t0 = time.perf_counter()
        export_lerobot(bags, work / "ours", camera_names=list(cams))
        lerobot_side = rewrite_with_lerobot(work / "ours", work / "theirs")
        import_lerobot(work / "theirs", work / "back")
        result = compare(bags, work / "back", cams)
        ok = result.get("same_episodes") and result["max_action_abs_diff"] < 1e-6 and \
            result["max_state_abs_diff"] < 1e-6 and result["min_image_psnr_db"] >= 35.0
        emit({"benchmark": "lerobot_roundtrip", "lerobot_version": getattr(lerobot, "__version__", "?"),
              "lerobot": lerobot_side, **result, "pass": bool(ok),
              "criteria": "same episodes and lengths; actions, states < 1e-6; images >= 35 dB PSNR (two lossy encodes)",
              "wall_s": time.perf_counter() - t0, "note": args.note}, args.out)
        return 0 if ok else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
