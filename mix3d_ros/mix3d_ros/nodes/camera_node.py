"""camera_node: synchronised, preprocessed multi-view observations for the policy.

Sources (parameter `source`):
- `topics`: the robot's `sensor_msgs/Image` topics (one per camera name, default
  `/camera/<name>/image_raw`); views are paired by stamp within `sync_tolerance` and the
  observation is stamped with the reference (first) view's stamp.
- `opencv`: `cv2.VideoCapture` per view (`devices`: a device index like "0" or a video file);
  frames are read at `rate` Hz; a live camera is stamped with the grab time, a video file with
  `start time + the frame's position in the file`, so stamps follow the file's timeline.

Every view is converted to RGB and resized to `image_size` x `image_size` by the policy's own
image rule (`mix3d_core.processor.image`: INTER_AREA shrinking, INTER_LINEAR enlarging); the latest
`/joint_states` is attached. Output: mix3d_msgs/Observation on `observation_topic`.

Stamps cannot latch the node. Observations are published in stamp order, but a frame stamped
more than `future_tolerance` ahead of this node's clock is dropped (and counted) before it can
become "the newest"; a reference frame more than `clock_jump` behind the last published stamp
means the source restarted or its clock was reset, so the node resynchronises on the new clock.
Frames a little behind (out of order) are dropped as stale, reference frames given up on because
no partner view came within `sync_tolerance` are counted as skew; both make /diagnostics WARN
and log a throttled line saying why.
"""
from __future__ import annotations

import sys
from collections import deque

import numpy as np

from mix3d_core import contract
from mix3d_ros import transport as tr
from mix3d_ros.nodes.params import Param, ParamError
from mix3d_ros.nodes.stage import Stage, run_stage


class CameraNode(Stage):
    NAME = "camera_node"
    PARAMS = (
        Param("source", str, "topics", "where views come from", choices=("topics", "opencv")),
        Param("camera_names", "str[]", list(contract.DEFAULT_CAMERAS), "view names, in the policy's camera order"),
        Param("image_topics", "str[]", ["auto"], "image topic per view; 'auto' = /camera/<name>/image_raw"),
        Param("devices", "str[]", ["0"], "opencv source per view: device index or video file path"),
        Param("image_size", int, 112, "square side the views are resized to (0 = keep size)", min=0),
        Param("sync_tolerance", float, 0.01, "max stamp difference (s) between views of one observation",
              min=0.0),
        Param("rate", float, 5.0, "opencv read rate (Hz); <= 0 = the video's own frame rate"),
        Param("loop_video", bool, False, "restart video files at their end"),
        Param("wait_for_subscriber", bool, False, "opencv: read no frame until the output has a subscriber "
              "(plays a video file from its first frame to a late listener)"),
        Param("joint_states_topic", str, contract.JOINT_STATES_TOPIC, "robot joint states attached to observations"),
        Param("future_tolerance", float, 0.5, "topics: drop frames stamped more than this (s) ahead of the "
              "node clock", min=0.0),
        Param("clock_jump", float, 1.0, "topics: a reference frame this much (s) older than the last "
              "published observation resets the stamp order (source restarted)", min=0.0),
    )

    def monitored_inputs(self):
        if self.p["source"] != "topics":
            return {}
        return {t: self.p["missing_input_timeout"] for t in self._topics()}

    def _topics(self) -> list[str]:
        names, topics = self.p["camera_names"], self.p["image_topics"]
        if topics == ["auto"]:
            return [contract.image_topic(n) for n in names]
        return topics

    def setup(self) -> None:
        names = self.p["camera_names"]
        if not names or len(set(names)) != len(names):
            raise ParamError(f"parameter 'camera_names' must be non-empty and unique, got {names}")
        self.pub = self.output_publisher(tr.OBSERVATION, self.p["observation_topic"], tr.qos_sensor())
        self.joint: tuple[list[str], np.ndarray, int] | None = None
        self.subscribe(tr.JOINT_STATE, self.p["joint_states_topic"], self._on_joint, tr.qos_sensor(),
                       monitored=False)
        self.last_published_ns = -1
        if self.p["source"] == "topics":
            self._setup_topics(names)
        else:
            self._setup_opencv(names)

    # ----------------------------------------------------------------------------- shared
    def _on_joint(self, msg) -> None:
        self.joint = (list(msg.name), np.array(msg.position, dtype=np.float64), tr.stamp_ns(msg.header.stamp))

    def _prepare(self, rgb: np.ndarray) -> np.ndarray:
        # the shared image rule (mix3d_core.processor.image): the policy stage then finds the
        # view at its size and does not resize it again
        from mix3d_core.processor import prepare_view

        return prepare_view(rgb, self.p["image_size"])

    def _publish(self, views: dict[str, np.ndarray], stamp_ns: int, t_start: float) -> None:
        import time

        self.last_published_ns = stamp_ns  # first: a view that fails to convert is not retried forever
        names, pos, jstamp = self.joint if self.joint else ([], np.zeros(0), None)
        msg = tr.observation_msg({n: self._prepare(v) for n, v in views.items()}, stamp_ns,
                                 joint_names=names, joint_positions=pos, joint_stamp_ns=jstamp)
        self.pub.publish(msg)
        self.monitor.published(self.p["observation_topic"], time.monotonic() - t_start)

    # ----------------------------------------------------------------------------- topics
    def _setup_topics(self, names: list[str]) -> None:
        topics = self._topics()
        if len(topics) != len(names):
            raise ParamError(f"parameter 'image_topics' has {len(topics)} entries for {len(names)} cameras")
        self.frames: dict[str, deque] = {n: deque(maxlen=10) for n in names}
        self.open_refs: dict[int, None] = {}  # reference stamps still waiting for partner views
        self.tol_ns = int(round(self.p["sync_tolerance"] * 1e9))
        self.future_ns = int(round(self.p["future_tolerance"] * 1e9))
        self.jump_ns = int(round(self.p["clock_jump"] * 1e9))
        for name, topic in zip(names, topics):
            self.subscribe(tr.IMAGE, topic, lambda msg, n=name: self._on_image(n, msg), tr.qos_sensor())

    def _on_image(self, name: str, msg) -> None:
        import time

        t0 = time.monotonic()
        stamp = tr.stamp_ns(msg.header.stamp)
        ahead = stamp - self.now_ns()
        if ahead > self.future_ns:
            self.reject("future", f"{name} frame stamped {ahead / 1e9:.3f} s ahead of this node's clock "
                        f"(tolerance {self.p['future_tolerance']} s): camera clock wrong or not synchronised",
                        error=False)
            return
        img = tr.image_array(msg, self.p["max_image_pixels"])  # Rejected (counted) if malformed
        ref_name = self.p["camera_names"][0]
        if name == ref_name and 0 <= self.last_published_ns and stamp <= self.last_published_ns:
            behind = self.last_published_ns - stamp
            if behind <= self.jump_ns:
                self.reject("stale", f"{name} frame {behind / 1e9:.3f} s older than the last published "
                            "observation (out of order or repeated)", error=False)
                return
            self.reject("clock_jump", f"{name} stamps went back by {behind / 1e9:.3f} s (source restarted "
                        "or clock reset): resynchronising on the new clock", error=False)
            for f in self.frames.values():
                f.clear()
            self.open_refs.clear()
            self.last_published_ns = -1
        self.frames[name].append((stamp, img))
        if name == ref_name:
            self.open_refs[stamp] = None
        self._try_publish(t0)
        self._give_up_unpaired()

    def _nearest(self, other: str, stamp: int):
        return min(self.frames[other], key=lambda f: abs(f[0] - stamp), default=None)

    def _try_publish(self, t0: float) -> None:
        ref_name = self.p["camera_names"][0]
        for ref_stamp, ref_img in reversed(self.frames[ref_name]):
            if ref_stamp <= self.last_published_ns:
                return
            chosen = {ref_name: ref_img}
            for other in self.p["camera_names"][1:]:
                best = self._nearest(other, ref_stamp)
                if best is None or abs(best[0] - ref_stamp) > self.tol_ns:
                    break
                chosen[other] = best[1]
            if len(chosen) == len(self.frames):
                self.open_refs.pop(ref_stamp, None)
                self._publish(chosen, ref_stamp, t0)
                return

    def _give_up_unpaired(self) -> None:
        """Count reference frames that can no longer be paired: a newer one was published, or every
        other view already has frames past the tolerance window (views arrive in stamp order)."""
        names = self.p["camera_names"]
        kept = {s for s, _ in self.frames[names[0]]}
        for s in list(self.open_refs):
            past = all(self.frames[o] and self.frames[o][-1][0] > s + self.tol_ns for o in names[1:])
            if s not in kept or s <= self.last_published_ns or past:
                del self.open_refs[s]
                gaps = [(o, self._nearest(o, s)) for o in names[1:]]
                why = ", ".join(f"{o} nearest {'none' if b is None else f'{abs(b[0] - s) / 1e6:.1f} ms'}"
                                for o, b in gaps)
                self.reject("skew", f"{names[0]} frame {s} has no partner view within sync_tolerance "
                            f"{self.p['sync_tolerance'] * 1e3:.1f} ms ({why})", error=False)

    # ----------------------------------------------------------------------------- opencv
    def _setup_opencv(self, names: list[str]) -> None:
        import cv2

        devices = self.p["devices"]
        if len(devices) != len(names):
            raise ParamError(f"parameter 'devices' has {len(devices)} entries for {len(names)} cameras")
        self.caps, self.is_file = [], []
        for dev in devices:
            cap = cv2.VideoCapture(int(dev)) if dev.isdigit() else cv2.VideoCapture(dev)
            if not cap.isOpened():
                raise ParamError(f"parameter 'devices': cannot open '{dev}' with OpenCV")
            self.caps.append(cap)
            self.is_file.append(not dev.isdigit())
        rate = self.p["rate"]
        if rate <= 0:
            fps = self.caps[0].get(cv2.CAP_PROP_FPS)
            rate = fps if fps and fps > 0 else 5.0
        self.t0_ns = self.now_ns()
        self.ended = False
        self.node.create_timer(1.0 / rate, self.safe(self._grab))

    def _grab(self) -> None:
        import time

        import cv2

        if self.ended:
            return
        t_start = time.monotonic()
        grab_ns = self.now_ns()
        if self.p["wait_for_subscriber"] and self.pub.get_subscription_count() == 0:
            self.t0_ns = grab_ns  # the file's timeline starts with the first frame read
            return
        views, file_ms = {}, None
        for name, cap, is_file in zip(self.p["camera_names"], self.caps, self.is_file):
            ok, frame = cap.read()
            if not ok and is_file and self.p["loop_video"]:
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self.t0_ns = grab_ns
                ok, frame = cap.read()
            if not ok:
                self.ended = True
                self.log.info(f"camera '{name}' has no more frames; stopped publishing")
                return
            if is_file and file_ms is None:
                file_ms = cap.get(cv2.CAP_PROP_POS_MSEC)  # after read(): the frame's own timestamp
            views[name] = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        stamp = self.t0_ns + int(round(file_ms * 1e6)) if file_ms is not None else grab_ns
        self._publish(views, stamp, t_start)

    def destroy(self) -> None:
        for cap in getattr(self, "caps", []):
            cap.release()
        super().destroy()


def main(argv: list[str] | None = None) -> int:
    return run_stage(CameraNode, argv)


if __name__ == "__main__":
    sys.exit(main())
