"""MP4 encode/decode of RGB frame streams with PyAV (for LeRobotDataset videos).

``lossless=True`` uses libx264 yuv444p at qp 0: no compression loss, only the RGB <-> YUV
conversion rounds (at most 2 levels).  Not libx264rgb: its stream decodes as ``gbrp``, which
LeRobot 0.4's ``get_video_info`` rejects ("Unknown format").  The default is libx264 yuv420p, what
LeRobot writes.  ``probe_video`` describes a written file the way LeRobot's ``get_video_info`` does
(codec and pixel format as the decoder reports them), so info.json says what the stream is.
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path

import av
import numpy as np


def codec_info(lossless: bool) -> tuple[str, str]:
    return ("libx264", "yuv444p") if lossless else ("libx264", "yuv420p")


class VideoWriter:
    def __init__(self, path: Path, fps: int, width: int, height: int, lossless: bool = False) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        codec, pix_fmt = codec_info(lossless)
        self._c = av.open(str(path), mode="w")
        self._s = self._c.add_stream(codec, rate=fps)
        self._s.width, self._s.height, self._s.pix_fmt = width, height, pix_fmt
        self._s.time_base = Fraction(1, fps)
        # every frame a keyframe would balloon files; a short GOP keeps episode seeks cheap
        self._s.options = {"qp": "0"} if lossless else {"crf": "18", "g": "10"}
        self._n = 0

    def write(self, rgb: np.ndarray) -> None:
        f = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        f.pts = self._n
        self._n += 1
        for packet in self._s.encode(f):
            self._c.mux(packet)

    def close(self) -> int:
        for packet in self._s.encode():
            self._c.mux(packet)
        self._c.close()
        return self._n


def probe_video(path: Path) -> dict:
    """The ``video.*`` entries of a LeRobot info.json feature, read from the file itself."""
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        channels = len(av.VideoFormat(s.pix_fmt).components)
        return {"video.height": s.height, "video.width": s.width, "video.codec": s.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt, "video.is_depth_map": False, "video.fps": int(s.base_rate),
                "video.channels": channels, "has_audio": bool(c.streams.audio)}


def write_video(path: Path, frames: Iterable[np.ndarray], fps: int, lossless: bool = False) -> int:
    it = iter(frames)
    first = next(it)
    w = VideoWriter(path, fps, first.shape[1], first.shape[0], lossless)
    w.write(first)
    for fr in it:
        w.write(fr)
    return w.close()


def read_video(path: Path) -> Iterator[tuple[float, np.ndarray]]:
    """(presentation time in seconds, uint8 [H, W, 3] RGB) for every frame, in order."""
    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        for frame in c.decode(stream):
            yield float(frame.pts * stream.time_base), frame.to_ndarray(format="rgb24")
