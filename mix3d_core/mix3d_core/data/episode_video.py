"""A watchable MP4 of one episode bag: every camera side by side, the instruction above, the
frame counter and the outcome below.

Used by `mix3d demo` (one MP4 per episode) and `mix3d replay --video` (any bag).  The first camera
(``primary`` when the bag has it) sets the clock: the video has one frame per image of it, and each
other camera contributes its image nearest in time.  The frame rate is the bag's own (median image
interval of the first camera), so a 5 Hz episode plays in real time.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from mix3d_core import contract
from mix3d_core.data.bag_reader import BagError, EpisodeInfo, open_bag
from mix3d_core.data.video import write_video

_BAND = 22          # px of the text bands above and below the views
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _nearest(stamps: np.ndarray, t: int) -> int:
    i = int(np.searchsorted(stamps, t))
    if i == len(stamps):
        return i - 1
    if i > 0 and t - stamps[i - 1] <= stamps[i] - t:
        return i - 1
    return i


def _text(img: np.ndarray, text: str, y: int, color=(255, 255, 255)) -> None:
    """Draw `text` at baseline y, shrunk to fit the width (long instructions stay readable)."""
    scale = 0.45
    (w, _), _ = cv2.getTextSize(text, _FONT, scale, 1)
    if w > img.shape[1] - 8:
        scale *= (img.shape[1] - 8) / w
    cv2.putText(img, text, (4, y), _FONT, scale, color, 1, cv2.LINE_AA)


def _outcome(info: EpisodeInfo) -> tuple[str, tuple[int, int, int]]:
    if info.success is None:
        return "outcome unknown (no episode end)", (200, 200, 200)
    return ("SUCCESS", (60, 220, 60)) if info.success else ("failure", (235, 70, 70))


def episode_frames(bag: str | Path) -> tuple[EpisodeInfo, list[np.ndarray], float]:
    """(episode metadata, annotated RGB frames, frames per second) of one bag."""
    with open_bag(bag) as reader:
        info = reader.episode()
        cams = contract.cameras_of_topics(reader.topics)
        if not cams:
            raise BagError(f"{reader.path}: no camera image topic (/camera/<name>/image_raw) to render")
        stamps: dict[str, list[int]] = {c: [] for c in cams}
        images: dict[str, list[np.ndarray]] = {c: [] for c in cams}
        topic_cam = {contract.image_topic(c): c for c in cams}
        for raw in reader.messages(topic_cam):
            msg = reader.decode(raw)
            cam = topic_cam[raw.topic]
            stamps[cam].append(contract.stamp_ns(msg.header.stamp))
            images[cam].append(contract.image_to_rgb(msg))
    clock = np.asarray(stamps[cams[0]], np.int64)
    order = {c: np.argsort(np.asarray(stamps[c], np.int64), kind="stable") for c in cams}
    sorted_stamps = {c: np.asarray(stamps[c], np.int64)[order[c]] for c in cams}
    h = images[cams[0]][0].shape[0]
    label, color = _outcome(info)
    frames = []
    for k, t in enumerate(clock):
        views = []
        for c in cams:
            rgb = images[c][order[c][_nearest(sorted_stamps[c], int(t))]]
            if rgb.shape[0] != h:
                rgb = cv2.resize(rgb, (round(rgb.shape[1] * h / rgb.shape[0]), h), interpolation=cv2.INTER_AREA)
            views.append(rgb)
        body = np.concatenate(views, axis=1)
        # libx264 yuv420p needs even sides
        W = body.shape[1] + body.shape[1] % 2
        H = h + 2 * _BAND + (h % 2)
        canvas = np.zeros((H, W, 3), np.uint8)
        canvas[_BAND:_BAND + h, : body.shape[1]] = body
        _text(canvas, info.instruction or info.task or info.episode_id, _BAND - 7)
        _text(canvas, f"{' | '.join(cams)}   frame {k + 1}/{len(clock)}   {label}", H - 7, color)
        frames.append(canvas)
    dt = np.diff(np.sort(clock))
    dt = dt[dt > 0]
    fps = float(1e9 / np.median(dt)) if len(dt) else 5.0
    return info, frames, fps


def render_episode_video(bag: str | Path, out: str | Path) -> tuple[Path, int]:
    """Write the bag's episode as an MP4 at `out`; returns (path, frame count)."""
    _, frames, fps = episode_frames(bag)
    out = Path(out)
    n = write_video(out, frames, fps=max(1, round(fps)))
    return out, n
