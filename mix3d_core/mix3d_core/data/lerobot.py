"""LeRobotDataset v3.0 export (bags -> dataset directory) and import (dataset -> bags).

Layout written (all episodes in file-000 of chunk-000 per kind, as LeRobot does until a file
reaches its size limit):
  meta/info.json, meta/stats.json, meta/tasks.parquet, meta/episodes/chunk-000/file-000.parquet,
  data/chunk-000/file-000.parquet, videos/observation.images.<camera>/chunk-000/file-000.mp4
One frame per control step (fps = control rate); ``action`` is the step's action a[t]. Feature
names are the bags' embodiment's (state layout, action names); an import builds the embodiment
from the dataset's features (`lerobot_embodiment`) and records it in every bag.
"""
from __future__ import annotations

import json
import logging
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from mix3d_core import contract
from mix3d_core.data.bag_writer import EpisodeBagWriter
from mix3d_core.data.dataset import BagDataset, DatasetConfig
from mix3d_core.data.lerobot_embodiment import dataset_embodiment
from mix3d_core.data.video import VideoWriter, probe_video, read_video

logger = logging.getLogger(__name__)

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
IMAGE_KEY = "observation.images.{}"
_SCALAR = {"dtype": "int64", "shape": [1], "names": None}


def _stats(x: np.ndarray, axis=0) -> dict:
    return {"min": x.min(axis).tolist(), "max": x.max(axis).tolist(), "mean": x.mean(axis).tolist(),
            "std": x.std(axis).tolist(), "count": [int(x.shape[0])]}


def _image_stats(px: np.ndarray) -> dict:
    """Per-channel stats of [P, 3] pixels in [0, 1], shaped (3, 1, 1) as LeRobot stores them."""
    return {s: np.asarray(val).reshape(-1, 1, 1).tolist() if s != "count" else val
            for s, val in _stats(px).items()}


def _tasks_table(tasks: list[str]) -> pa.Table:
    # LeRobot reads this with pandas: the task string is the DataFrame index
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": tasks})
    pandas_meta = {"index_columns": ["task"], "column_indexes": [
        {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
         "metadata": {"encoding": "UTF-8"}}], "columns": [
        {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


_ROBOT_TYPES = {contract.WIDOWX.name: "wx250s", contract.WIDOWX_JOINT.name: "wx250s"}  # LeRobot's name for it


def export_lerobot(bags: str | Path | Sequence[str | Path], out: str | Path, *, fps: int | None = None,
                   camera_names: Sequence[str] = contract.DEFAULT_CAMERAS, lossless: bool = False,
                   robot_type: str | None = None) -> dict:
    """Write a LeRobotDataset v3.0 directory from bag directories; returns info.json's content.
    fps (default: the embodiment's control rate), feature names and robot_type (default: the
    embodiment's name) come from the bags' embodiment; bags of two robots are refused."""
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out}: exists and is not empty")
    ds = BagDataset(bags, DatasetConfig(camera_names=tuple(camera_names), chunk_len=1))
    if not ds.episodes:
        raise ValueError(f"no readable bag in {bags} (skipped: {ds.skipped})")
    H, W, _ = ds.frame(0, 0, 0, resize=False).shape
    ds = BagDataset([], DatasetConfig(camera_names=tuple(camera_names), image_size=(H, W), chunk_len=1),
                    _episodes=ds.episodes)
    emb = ds.embodiment
    fps = int(round(emb.control_hz)) if fps is None else fps
    robot_type = robot_type or _ROBOT_TYPES.get(emb.name, emb.name)
    tasks = list(dict.fromkeys(e.instruction for e in ds.episodes))
    keys = [IMAGE_KEY.format(c) for c in camera_names]
    writers = {k: VideoWriter(out / VIDEO_PATH.format(video_key=k, chunk_index=0, file_index=0), fps, W, H,
                              lossless) for k in keys}
    img_sum = {k: [] for k in keys}
    ep_img: dict[str, list] = {k: [] for k in keys}
    cols: dict[str, list] = {c: [] for c in ("timestamp", "frame_index", "episode_index", "index",
                                             "task_index", "observation.state", "action")}
    ep_rows: list[dict] = []
    index = 0
    for e, ep in enumerate(tqdm(ds.episodes, desc="export-lerobot", unit="episode")):
        n = len(ep)
        for t in range(n):
            for v, k in enumerate(keys):
                rgb = ds.frame(e, v, t)
                writers[k].write(rgb)
                if t % 5 == 0:  # image stats from a subsample of frames
                    ep_img[k].append(rgb.reshape(-1, 3).astype(np.float32) / 255.0)
        cols["timestamp"] += [t / fps for t in range(n)]
        cols["frame_index"] += list(range(n))
        cols["episode_index"] += [e] * n
        cols["index"] += list(range(index, index + n))
        cols["task_index"] += [tasks.index(ep.instruction)] * n
        cols["observation.state"] += ep.state.tolist()
        cols["action"] += ep.actions.tolist()
        from_ts = index / fps
        row = {"episode_index": e, "tasks": [ep.instruction], "length": n,
               "data/chunk_index": 0, "data/file_index": 0,
               "dataset_from_index": index, "dataset_to_index": index + n,
               "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
               "mix3d/episode_id": ep.episode_id, "mix3d/task": ep.task,
               "mix3d/success": -1 if ep.success is None else int(ep.success)}
        # LeRobot's writer keeps each episode's statistics in its row (aggregate/delete use them)
        ep_cols = {"timestamp": np.arange(n, dtype=np.float32)[:, None] / fps,
                   "frame_index": np.arange(n)[:, None], "episode_index": np.full((n, 1), e),
                   "index": np.arange(index, index + n)[:, None],
                   "task_index": np.full((n, 1), tasks.index(ep.instruction)),
                   "observation.state": ep.state, "action": ep.actions}
        for name, x in ep_cols.items():
            row |= {f"stats/{name}/{st}": v for st, v in _stats(np.asarray(x, np.float64)).items()}
        for k in keys:
            px = np.concatenate(ep_img[k])
            row |= {f"stats/{k}/{st}": v for st, v in _image_stats(px).items()}
            img_sum[k].append(px)
            ep_img[k] = []
        for k in keys:
            row |= {f"videos/{k}/chunk_index": 0, f"videos/{k}/file_index": 0,
                    f"videos/{k}/from_timestamp": from_ts, f"videos/{k}/to_timestamp": (index + n) / fps}
        ep_rows.append(row)
        index += n
    for w in writers.values():
        w.close()
    ds.close()

    # fixed-size vectors as LeRobot writes them (HF datasets Sequence(length=n): fixed_size_list)
    state_t = pa.list_(pa.float32(), len(cols["observation.state"][0]))
    action_t = pa.list_(pa.float32(), len(cols["action"][0]))
    data = pa.table({
        "timestamp": pa.array(cols["timestamp"], pa.float32()),
        "frame_index": pa.array(cols["frame_index"], pa.int64()),
        "episode_index": pa.array(cols["episode_index"], pa.int64()),
        "index": pa.array(cols["index"], pa.int64()),
        "task_index": pa.array(cols["task_index"], pa.int64()),
        "observation.state": pa.array(cols["observation.state"], state_t),
        "action": pa.array(cols["action"], action_t),
    })
    for rel, table in ((DATA_PATH.format(chunk_index=0, file_index=0), data),
                       (EPISODES_PATH.format(chunk_index=0, file_index=0), pa.Table.from_pylist(ep_rows)),
                       ("meta/tasks.parquet", _tasks_table(tasks))):
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, out / rel)

    state = np.asarray(cols["observation.state"], np.float32)
    action = np.asarray(cols["action"], np.float32)
    stats = {"observation.state": _stats(state), "action": _stats(action)}
    for k in keys:
        stats[k] = _image_stats(np.concatenate(img_sum[k]))  # [P, 3] pixels
    features = {
        "observation.state": {"dtype": "float32", "shape": [state.shape[1]],
                              "names": list(emb.state_names)},
        "action": {"dtype": "float32", "shape": [action.shape[1]], "names": list(emb.action_names)},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": _SCALAR, "episode_index": _SCALAR, "index": _SCALAR, "task_index": _SCALAR,
    }
    for k in keys:
        features[k] = {"dtype": "video", "shape": [H, W, 3], "names": ["height", "width", "channels"],
                       "info": probe_video(out / VIDEO_PATH.format(video_key=k, chunk_index=0, file_index=0))}
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
            "total_episodes": len(ds.episodes), "total_frames": index, "total_tasks": len(tasks),
            "chunks_size": 1000, "data_files_size_in_mb": 100, "video_files_size_in_mb": 500,
            "fps": fps, "splits": {"train": f"0:{len(ds.episodes)}"},
            "data_path": DATA_PATH, "video_path": VIDEO_PATH, "features": features}
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    logger.info("exported %d episodes / %d frames to %s", len(ds.episodes), index, out)
    return info


def _read_parquets(root: Path, subdir: str) -> pa.Table:
    files = sorted((root / subdir).glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root / subdir}: no parquet files")
    return pa.concat_tables([pq.read_table(f) for f in files])


def _image_cell(root: Path, cell: dict) -> np.ndarray:
    """An HF datasets Image cell ({"bytes", "path"}, PNG as LeRobot writes it) -> uint8 [H, W, 3]."""
    import io

    from PIL import Image

    src = io.BytesIO(cell["bytes"]) if cell.get("bytes") else root / cell["path"]
    with Image.open(src) as im:
        return np.asarray(im.convert("RGB"))


# features every LeRobot dataset has (bookkeeping) and the two we map to joint states and chunks
_BOOKKEEPING = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_MAPPED = ("observation.state", "action")


def plan_import(feats: Mapping[str, dict], camera_map: Mapping[str, str], skip_unknown: bool,
                where: str = "dataset") -> tuple[list[str], list[str], list[str]]:
    """(camera feature keys, our camera names for them, skipped feature keys) of a LeRobot
    ``features`` table. Cameras are the image and video features (``use_videos`` False or True);
    ``camera_map`` renames them (key or short name -> ours). A feature with no place in a bag is a
    ValueError listing every feature found, unless ``skip_unknown`` (then it is returned as skipped)."""
    video_keys = [k for k, f in feats.items() if f.get("dtype") in ("video", "image")]
    if not video_keys:
        raise ValueError(f"{where}: no image or video feature among {sorted(feats)}")
    missing = [k for k in _MAPPED if k not in feats]
    if missing:
        raise ValueError(f"{where}: no {' or '.join(missing)} feature; features found: {sorted(feats)}")
    unknown = [k for k in feats if k not in video_keys and k not in _MAPPED and k not in _BOOKKEEPING]
    if unknown and not skip_unknown:
        raise ValueError(f"{where}: features with no place in a mix3d bag: {unknown} (features found: "
                         f"{sorted(feats)}); pass --skip-unknown to import without them")
    short = [k.removeprefix("observation.images.").removeprefix("observation.") for k in video_keys]
    unused = set(camera_map) - set(video_keys) - set(short)
    if unused:
        raise ValueError(f"{where}: --camera-map names {sorted(unused)}, but the cameras are {short} "
                         f"(keys {video_keys})")
    cams = [camera_map.get(k, camera_map.get(n, n)) for k, n in zip(video_keys, short)]
    bad = [c for c in cams if not c or "/" in c]
    if bad or len(set(cams)) != len(cams):
        raise ValueError(f"{where}: camera names {cams} must be distinct and contain no '/'")
    return video_keys, cams, unknown


def import_lerobot(root: str | Path, out_bags: str | Path, *, stamp0_ns: int = 1_000_000_000,
                   camera_map: Mapping[str, str] | None = None, skip_unknown: bool = False) -> list[Path]:
    """Write one bag per episode of a LeRobotDataset v3.x directory; returns the bag paths.
    ``camera_map`` renames cameras ({"top": "primary"}); see `plan_import` for what is refused.
    The bags are written in a temporary folder beside `out_bags` and moved in only when every
    episode is written: a failure leaves no partial bag."""
    root, out_bags = Path(root), Path(out_bags)
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"{info_path}: not a LeRobot dataset ({exc})") from exc
    if not str(info.get("codebase_version", "")).startswith("v3"):
        raise ValueError(f"{info_path}: codebase_version {info.get('codebase_version')!r}, need v3.x")
    fps = int(info["fps"])
    feats = info["features"]
    video_keys, cams, skipped = plan_import(feats, camera_map or {}, skip_unknown, where=str(info_path))
    if skipped:
        logger.warning("import-lerobot: skipped features with no place in a bag (--skip-unknown): %s",
                       ", ".join(skipped))
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pydict()
    task_of = dict(zip(tasks["task_index"], tasks.get("task") or tasks.get("__index_level_0__")))
    episodes = _read_parquets(root, "meta/episodes").to_pylist()
    data = _read_parquets(root, "data")
    ep_col = np.asarray(data["episode_index"])
    state = np.asarray(data["observation.state"].to_pylist(), np.float64)
    action = np.asarray(data["action"].to_pylist(), np.float64)
    task_idx = np.asarray(data["task_index"])
    emb = dataset_embodiment(info, video_keys, cams, state, action, str(info_path))
    ids = [ep.get("mix3d/episode_id") or f"episode_{int(ep['episode_index']):06d}" for ep in episodes]
    taken = [i for i in ids if (out_bags / i).exists()]
    if taken:
        raise FileExistsError(f"{out_bags}: bags {taken[:3]} exist already; import into another folder")
    out_bags.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_bags.name}.importing-", dir=out_bags.parent))
    try:
        written = _write_bags(root, info, feats, video_keys, cams, emb, episodes, ids, data, ep_col, state,
                              action, task_idx, task_of, fps, stamp0_ns, staging)
        out_bags.mkdir(parents=True, exist_ok=True)
        return [bag.replace(out_bags / bag.name) for bag in written]
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _write_bags(root, info, feats, video_keys, cams, emb, episodes, ids, data, ep_col, state, action, task_idx,
                task_of, fps, stamp0_ns, out_bags) -> list[Path]:
    """One bag per episode into `out_bags` (the import's staging folder)."""
    # decode each video file once, frames keyed by (file, frame number at fps)
    frames: dict[tuple[str, Path], dict[int, np.ndarray]] = {}

    def video_frames(key: str, ep: dict) -> dict[int, np.ndarray]:
        path = root / info["video_path"].format(video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"],
                                                file_index=ep[f"videos/{key}/file_index"])
        if (key, path) not in frames:
            frames.clear()
            frames[(key, path)] = {int(round(t * fps)): rgb for t, rgb in read_video(path)}
        return frames[(key, path)]

    out: list[Path] = []
    for ep, ep_id in zip(tqdm(episodes, desc="import-lerobot", unit="episode"), ids):
        e = int(ep["episode_index"])
        rows = np.nonzero(ep_col == e)[0]
        instruction = task_of[int(task_idx[rows[0]])] if len(rows) else (ep.get("tasks") or [""])[0]
        success = ep.get("mix3d/success", -1)
        with EpisodeBagWriter(out_bags, ep_id, embodiment=emb) as w:
            w.start_episode(stamp0_ns - 1, task=ep.get("mix3d/task") or instruction, instruction=instruction)
            for t, r in enumerate(rows):
                ts = stamp0_ns + int(round(t * 1e9 / fps))
                for k, cam in zip(video_keys, cams):
                    if feats[k]["dtype"] == "image":
                        rgb = _image_cell(root, data[k][int(r)].as_py())
                        w.write(contract.image_topic(cam), contract.IMAGE, contract.image_msg(rgb, ts, f"{cam}_optical_frame"), ts)
                        continue
                    first = int(round(ep[f"videos/{k}/from_timestamp"] * fps))
                    rgb = video_frames(k, ep).get(first + t)
                    if rgb is None:
                        raise ValueError(f"{root}: video {k} has no frame {first + t} for episode {e}")
                    w.write(contract.image_topic(cam), contract.IMAGE, contract.image_msg(rgb, ts, f"{cam}_optical_frame"), ts)
                w.write(contract.JOINT_STATES_TOPIC, contract.JOINT_STATE,
                        contract.joint_state_msg(emb.joint_names, state[r], None, ts), ts)
                w.write_action_chunk(action[r], ts)
            end = stamp0_ns + int(round(len(rows) * 1e9 / fps))
            if success in (0, 1):
                w.end_episode(end, success=bool(success), steps=len(rows))
        out.append(w.path)
    return out
