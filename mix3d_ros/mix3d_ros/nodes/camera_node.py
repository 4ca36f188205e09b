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

Stamps cannot latch the node: the synchronisation of `topics` is `mix3d_ros.nodes.view_sync`
(shared with policy_node's `input: topics`), where the rules for future, stale, skewed and
clock-jumping frames are described.
"""
from __future__ import annotations

import sys

import numpy as np

from mix3d_ros import transport as tr
from mix3d_ros.nodes.joint_params import JOINT_PARAMS, joint_mapper, param_embodiment
from mix3d_ros.nodes.params import Param, ParamError
from mix3d_ros.nodes.stage import Stage, run_stage
from mix3d_ros.nodes.view_sync import VIEW_PARAMS, ViewSync, image_topics


class CameraNode(Stage):
    NAME = "camera_node"
    PARAMS = VIEW_PARAMS + JOINT_PARAMS + (
        Param("source", str, "topics", "where views come from", choices=("topics", "opencv")),
        Param("devices", "str[]", ["0"], "opencv source per view: device index or video file path"),
        Param("image_size", int, 112, "square side the views are resized to (0 = keep size)", min=0),
        Param("rate", float, 5.0, "opencv read rate (Hz); <= 0 = the video's own frame rate"),
        Param("loop_video", bool, False, "restart video files at their end"),
        Param("wait_for_subscriber", bool, False, "opencv: read no frame until the output has a subscriber "
              "(plays a video file from its first frame to a late listener)"),
    )

    def resolve_params(self) -> None:
        self.robot = param_embodiment(self.p)  # cameras and joints of the robot (default the WidowX)
        if not self.p["camera_names"]:
            self.p["camera_names"] = list(self.robot.camera_names)

    def monitored_inputs(self):
        if self.p["source"] != "topics":
            return {}
        return {t: self.p["missing_input_timeout"] for t in image_topics(self.p)}

    def setup(self) -> None:
        self.pub = self.output_publisher(tr.OBSERVATION, self.p["observation_topic"], tr.qos_sensor())
        self.sync = ViewSync(self, self._publish_views, joint_mapper(self.p, self.robot, policy_state=False),
                             subscribe_images=self.p["source"] == "topics")
        if self.p["source"] == "opencv":
            self._setup_opencv(self.p["camera_names"])

    def _prepare(self, rgb: np.ndarray) -> np.ndarray:
        # the shared image rule (mix3d_core.processor.image): the policy stage then finds the
        # view at its size and does not resize it again
        from mix3d_core.processor import prepare_view

        return prepare_view(rgb, self.p["image_size"])

    def _publish_views(self, views: dict[str, np.ndarray], stamp_ns: int, joint, t_start: float) -> None:
        import time

        names, pos, jstamp = joint if joint else ([], np.zeros(0), None)
        msg = tr.observation_msg({n: self._prepare(v) for n, v in views.items()}, stamp_ns,
                                 joint_names=names, joint_positions=pos, joint_stamp_ns=jstamp)
        self.pub.publish(msg)
        self.monitor.published(self.p["observation_topic"], time.monotonic() - t_start)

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
        self.sync.publish(views, stamp, t_start)

    def destroy(self) -> None:
        for cap in getattr(self, "caps", []):
            cap.release()
        super().destroy()


def main(argv: list[str] | None = None) -> int:
    return run_stage(CameraNode, argv)


if __name__ == "__main__":
    sys.exit(main())
