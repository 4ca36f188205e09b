"""Per-bag index for the training dataset: step stamps, state, actions and image locations.

Alignment rule (what a training sample at control step t is):

* When the bag has ``/mix3d/executed_action`` (what the robot side executed each control tick,
  stamped with the observation it followed; docs/interfaces.md), the control steps are those
  messages ordered by ``header.stamp`` and a[t] is the executed action.  Ticks the robot held for
  lack of a chunk (frame_id ``hold``) are not steps: nobody commanded them.
* Otherwise (in-process ``mix3d collect`` bags, bags recorded before the robot published its
  executed actions) the control steps are the ``/mix3d/action_chunk`` messages by
  ``header.stamp`` (the stamp of the observation the chunk was computed from; docs/architecture.md,
  "Robot boundary contract") and a[t] is the *first point* of step t's chunk.  The scripted expert writes one-point
  chunks each step, so that is exactly the executed action.  A live policy's chunks overlap and
  the robot executes only some of their points, so a bag with multi-point chunks and no executed
  actions gets a warning: its actions are what was planned, not necessarily what was done.
* A duplicated stamp keeps the last message received.
* The state is assembled from each joint state by name, in the embodiment's state layout
  (`processor.state.StateAssembler`, positions as recorded); a joint state lacking a joint of
  the layout, or actions named otherwise than the embodiment's, is an error naming the bag. The
  embodiment is the bag's (metadata.yaml ``mix3d.embodiment``); a bag recorded before bags
  carried one is the WidowX in the control mode its action names say, seen through its cameras.
* The views at step t are, per camera, the image whose ``header.stamp`` equals the step stamp, or
  else the latest image stamped at most ``tolerance_ns`` before it; the joint state is chosen the
  same way from ``/joint_states``.  A step with a missing view or state is dropped (and logged).
* The instruction is the last ``/mix3d/instruction`` message, else the EpisodeEvent instruction.
* ``altered[t]`` marks a step whose executed action was not its label: a recovery demo's kick or
  a driver policy's step (``mix3d collect`` lists them as ``mix3d.altered_steps`` in
  metadata.yaml, one index per action chunk in stamp order). From the next step on the expert's
  labels answer a state it did not lead to, so a training chunk stops there
  (``BagDataset.action_window``). Bags without the key have no altered step.

Only small messages are kept in memory; for images the index stores where the message lies in
the MCAP file (file, chunk offset, channel, log time) so a view is read and decoded on access.
Indexes are cached next to the bag (``mix3d_index.npz``, no pickle) and rebuilt when the bag
files or the index parameters change.
"""
from __future__ import annotations

import functools
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mix3d_core import contract
from mix3d_core.contract import Embodiment, legacy_embodiment
from mix3d_core.data.bag_reader import EMBODIMENT_FIELD, BagError, bag_files, embodiment_of, read_custom_data
from mix3d_core.data.mcap_scan import McapFileError, ScanResult, scan_chunks
from mix3d_core.contract import mix3d_typestore
from mix3d_core.processor.state import Rejected, StateAssembler

logger = logging.getLogger(__name__)

INDEX_VERSION = 4  # 3: the altered-step flags; 4: the embodiment, state by its layout
CACHE_NAME = "mix3d_index.npz"


@dataclass
class EpisodeIndex:
    bag: Path
    files: list[Path]
    stamps: np.ndarray        # [N] int64 step stamps (ns)
    state: np.ndarray         # [N, d_s] float32
    actions: np.ndarray       # [N, d_a] float32
    img_file: np.ndarray      # [V, N] int32 index into files
    img_offset: np.ndarray    # [V, N] int64 chunk record offset
    img_channel: np.ndarray   # [V, N] int32 MCAP channel id
    img_time: np.ndarray      # [V, N] int64 log time
    altered: np.ndarray       # [N] bool: the executed action was not the label (module doc)
    instruction: str
    task: str
    episode_id: str
    success: bool | None
    truncated: bool
    state_names: list[str]
    embodiment: Embodiment

    def __len__(self) -> int:
        return len(self.stamps)


def _cache_key(files: list[Path], cameras: tuple[str, ...], tolerance_ns: int) -> str:
    stats = [(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files]
    return json.dumps([INDEX_VERSION, stats, list(cameras), tolerance_ns])


def _pick(stamps: np.ndarray, s: int, tolerance_ns: int) -> int:
    """Index of the latest stamp <= s within tolerance, or -1."""
    j = int(np.searchsorted(stamps, s, side="right")) - 1
    return j if j >= 0 and s - stamps[j] <= tolerance_ns else -1


def build_index(bag: str | Path, cameras: tuple[str, ...], tolerance_ns: int,
                cache: bool = True) -> EpisodeIndex:
    bag_dir, files = bag_files(bag)
    key = _cache_key(files, cameras, tolerance_ns)
    cache_path = bag_dir / CACHE_NAME
    if cache and cache_path.is_file():
        idx = _load_cache(cache_path, key, bag_dir, files)
        if idx is not None:
            return idx
    idx = _scan(bag_dir, files, cameras, tolerance_ns)
    if cache and not idx.truncated:
        _save_cache(cache_path, key, idx)
    return idx


def _scan(bag_dir: Path, files: list[Path], cameras, tolerance_ns: int) -> EpisodeIndex:
    ts = mix3d_typestore()
    custom = read_custom_data(bag_dir)
    emb = embodiment_of(custom, bag_dir) if custom.get(EMBODIMENT_FIELD) else None
    action_names: list[str] | None = None
    cam_topic = {contract.image_topic(c): v for v, c in enumerate(cameras)}
    imgs: list[list[tuple[int, int, int, int, int]]] = [[] for _ in cameras]  # stamp, file, off, ch, t
    joints: list[tuple[int, np.ndarray]] = []
    chunks: dict[int, np.ndarray] = {}
    executed: dict[int, np.ndarray] = {}
    longest_chunk, holds = 0, 0
    instruction, event, state_names = "", None, []
    truncated = False
    found_cams: set[str] = set()
    for fi, file in enumerate(files):
        scan = ScanResult()
        try:
            for chunk in scan_chunks(file, scan):
                for m in chunk.messages:
                    topic = scan.channels[m.channel_id].topic
                    if contract.is_image_topic(topic):
                        found_cams.add(contract.camera_of(topic))
                    if topic in cam_topic:
                        hdr = ts.deserialize_cdr(m.data, contract.IMAGE).header
                        imgs[cam_topic[topic]].append((contract.stamp_ns(hdr.stamp), fi, chunk.offset,
                                                       m.channel_id, m.log_time))
                    elif topic == contract.JOINT_STATES_TOPIC:
                        js = ts.deserialize_cdr(m.data, contract.JOINT_STATE)
                        joints.append((contract.stamp_ns(js.header.stamp), js))
                        state_names = state_names or list(js.name)
                    elif topic == contract.ACTION_TOPIC:
                        tr = ts.deserialize_cdr(m.data, contract.TRAJECTORY)
                        if tr.points:
                            chunks[contract.stamp_ns(tr.header.stamp)] = np.asarray(tr.points[0].positions)
                            longest_chunk = max(longest_chunk, len(tr.points))
                            action_names = action_names or list(tr.joint_names)
                    elif topic == contract.EXECUTED_ACTION_TOPIC:
                        tr = ts.deserialize_cdr(m.data, contract.TRAJECTORY)
                        if tr.header.frame_id == contract.HOLD_FRAME:
                            holds += 1
                        elif tr.points:
                            executed[contract.stamp_ns(tr.header.stamp)] = np.asarray(tr.points[0].positions)
                    elif topic == contract.INSTRUCTION_TOPIC:
                        instruction = ts.deserialize_cdr(m.data, contract.STRING).data
                    elif topic == contract.EPISODE_TOPIC:
                        ev = ts.deserialize_cdr(m.data, scan.msgtype(m.channel_id))
                        if event is None or ev.event == contract.EVENT_END or event.event != contract.EVENT_END:
                            event = ev
        except McapFileError as exc:
            raise BagError(str(exc)) from exc
        if scan.truncated:
            truncated = True
            logger.warning("%s: incomplete bag (writer killed?); indexed up to the last complete "
                           "chunk (%s)", file, scan.reason)
    steps = _steps(bag_dir, chunks, executed, longest_chunk, holds)
    altered = set() if executed else _altered_stamps(bag_dir, custom, sorted(chunks))
    emb = _embodiment(bag_dir, emb, action_names, found_cams)
    missing = [c for c, v in zip(cameras, imgs) if not v]
    if missing:
        # the usual cause is a dataset with other camera names: say which it has and how to train on it
        raise BagError(f"{bag_dir}: no images for camera(s) {missing}; the bag has cameras "
                       f"{sorted(found_cams)}: train with --cameras-from-data or "
                       f"--set policy.camera_names=[{','.join(sorted(found_cams))}]"
                       if found_cams else f"{bag_dir}: no images for camera(s) {missing}; the bag has no camera")
    for v in imgs:
        v.sort()
    joints.sort(key=lambda x: x[0])
    joints = _states(bag_dir, emb, joints)
    img_stamps = [np.array([x[0] for x in v], dtype=np.int64) for v in imgs]
    js_stamps = np.array([x[0] for x in joints], dtype=np.int64)

    rows, dropped = [], 0
    for s in sorted(steps):
        js = _pick(js_stamps, s, tolerance_ns)
        views = [_pick(st, s, tolerance_ns) for st in img_stamps]
        if js < 0 or min(views, default=0) < 0:
            dropped += 1
            continue
        rows.append((s, js, views))
    if dropped:
        logger.warning("%s: dropped %d of %d steps without a matching view or joint state",
                       bag_dir, dropped, len(steps))
    if not rows:
        raise BagError(f"{bag_dir}: no step has all views {list(cameras)} and a joint state")
    V, N = len(cameras), len(rows)
    loc = np.zeros((4, V, N), dtype=np.int64)
    for n, (_, _, views) in enumerate(rows):
        for v, j in enumerate(views):
            loc[:, v, n] = imgs[v][j][1:]
    if event is not None and not instruction:
        instruction = event.instruction
    return EpisodeIndex(
        bag=bag_dir, files=files,
        stamps=np.array([r[0] for r in rows], dtype=np.int64),
        state=np.stack([joints[r[1]][1] for r in rows]).astype(np.float32),
        actions=np.stack([steps[r[0]] for r in rows]).astype(np.float32),
        img_file=loc[0].astype(np.int32), img_offset=loc[1], img_channel=loc[2].astype(np.int32),
        img_time=loc[3], altered=np.array([r[0] in altered for r in rows], dtype=bool),
        instruction=instruction or (event.task if event else ""),
        task=event.task if event else "", episode_id=event.episode_id if event else bag_dir.name,
        success=bool(event.success) if event is not None and event.event == contract.EVENT_END else None,
        truncated=truncated, state_names=state_names, embodiment=emb,
    )


def _embodiment(bag_dir: Path, emb: Embodiment | None, action_names: list[str] | None,
                found_cams: set[str]) -> Embodiment:
    """The bag's embodiment (module doc), its action names checked against the chunks'."""
    if emb is None:
        cams = contract.cameras_of_topics(contract.image_topic(c) for c in found_cams) or None
        try:
            return legacy_embodiment(action_names or contract.EE_ACTION_NAMES, cams)
        except ValueError as exc:
            raise BagError(f"{bag_dir}: {exc}") from None
    if action_names is not None and tuple(action_names) != emb.action_names:
        raise BagError(f"{bag_dir}: action chunks name {action_names}, its embodiment '{emb.name}' "
                       f"{list(emb.action_names)}")
    return emb


def _states(bag_dir: Path, emb: Embodiment, joints: list) -> list[tuple[int, np.ndarray]]:
    """(stamp, JointState) -> (stamp, state [d_s]) by the embodiment's layout, as recorded."""
    assemble = StateAssembler(emb, check_limits=False)
    try:
        return [(t, assemble(js.name, js.position, js.velocity)) for t, js in joints]
    except Rejected as exc:
        hint = "" if EMBODIMENT_FIELD in read_custom_data(bag_dir) else \
            " (the bag names no embodiment, so it is read as the WidowX: record or import it again)"
        raise BagError(f"{bag_dir}: a joint state does not fit embodiment '{emb.name}': {exc}{hint}") from None


def _steps(bag_dir: Path, chunks: dict, executed: dict, longest_chunk: int, holds: int) -> dict:
    """stamp -> a[t]: the executed actions when the bag has them, else the chunks' first points."""
    if executed:
        return executed
    if holds:
        raise BagError(f"{bag_dir}: the robot held on all {holds} ticks of "
                       f"{contract.EXECUTED_ACTION_TOPIC}: no commanded step to train on")
    if not chunks:
        raise BagError(f"{bag_dir}: no {contract.ACTION_TOPIC} or {contract.EXECUTED_ACTION_TOPIC} messages, "
                       "nothing to train on")
    if longest_chunk > 1:
        logger.warning("%s: no %s (bag recorded before the robot side published it): actions are the "
                       "first points of the %s chunks, which may differ from what the robot executed",
                       bag_dir, contract.EXECUTED_ACTION_TOPIC, contract.ACTION_TOPIC)
    return chunks


def _altered_stamps(bag_dir: Path, custom: dict[str, str], chunk_stamps: list[int]) -> set[int]:
    """Stamps of the steps metadata.yaml lists as altered (``mix3d.altered_steps``: indices into
    the action chunks in stamp order); an index beyond the chunks is an error naming the bag."""
    raw = custom.get("mix3d.altered_steps", "").strip()
    if not raw:
        return set()
    try:
        steps = [int(x) for x in raw.split(",")]
    except ValueError as exc:
        raise BagError(f"{bag_dir}: metadata.yaml mix3d.altered_steps is not a list of step indices: {raw[:60]!r}") from exc
    bad = [i for i in steps if not 0 <= i < len(chunk_stamps)]
    if bad:
        raise BagError(f"{bag_dir}: mix3d.altered_steps names steps {bad[:3]} of {len(chunk_stamps)}")
    return {chunk_stamps[i] for i in steps}


_ARRAYS = ("stamps", "state", "actions", "img_file", "img_offset", "img_channel", "img_time", "altered")


def _save_cache(path: Path, key: str, idx: EpisodeIndex) -> None:
    meta = dict(key=key, instruction=idx.instruction, task=idx.task, episode_id=idx.episode_id,
                success=idx.success, state_names=idx.state_names, embodiment=idx.embodiment.to_json())
    try:
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez(tmp, meta=np.array(json.dumps(meta)), **{k: getattr(idx, k) for k in _ARRAYS})
        tmp.replace(path)
    except OSError as exc:  # read-only corpus: the index stays in memory
        logger.debug("cannot cache index at %s: %s", path, exc)


@functools.lru_cache(maxsize=64)
def _parsed(text: str) -> Embodiment:
    """A cached index's embodiment: a corpus has a few, and warm indexing stays one file read per bag."""
    return Embodiment.from_json(text)


def _load_cache(path: Path, key: str, bag_dir: Path, files: list[Path]) -> EpisodeIndex | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            if meta.pop("key") != key:
                return None
            arrays = {k: z[k] for k in _ARRAYS}
        meta["embodiment"] = _parsed(meta["embodiment"])
    except (OSError, KeyError, ValueError) as exc:
        logger.warning("%s: ignoring unreadable index cache (%s)", path, exc)
        return None
    return EpisodeIndex(bag=bag_dir, files=files, truncated=False, **arrays, **meta)
