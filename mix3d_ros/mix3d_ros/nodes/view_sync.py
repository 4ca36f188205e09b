"""Views from the robot's camera topics, paired by stamp, with the newest joint state: the one
implementation behind camera_node (`source: topics`) and policy_node (`input: topics`).

A joint state is checked where it enters the graph (`JointMapper`: names, finiteness, limits) and
counted when it is bad; observations then carry no joint state until a good one arrives.

Views are paired by stamp within `sync_tolerance`; the observation is stamped with the reference
(first) view's stamp and published in stamp order. Stamps cannot latch it: a frame stamped more
than `future_tolerance` ahead of the node's clock is dropped (and counted) before it can become
"the newest"; a reference frame more than `clock_jump` behind the last published stamp means the
source restarted or its clock was reset, so the sync starts over on the new clock, once frames on
it confirm it (`gating.BackJump`; a lone frame stamped an hour ago is dropped as far_past, never
published). Frames a little behind (out of order) are dropped as stale; reference frames given up
on because no partner view came within `sync_tolerance` are counted as skew; views smaller than
`min_image_size` as undersize. A flood is thinned where it enters: at most `max_rate` observations
per second of stamps are published, the newest ones (the rest counted as decimated).
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable

import numpy as np

from mix3d_core import contract
from mix3d_ros import transport as tr
from mix3d_ros.input_guard import check_min_size
from mix3d_ros.nodes.gating import BackJump
from mix3d_ros.nodes.params import Param, ParamError

VIEW_PARAMS = (
    Param("camera_names", "str[]", [], "view names, in the policy's camera order; empty = the checkpoint's "
          "cameras (policy_node) or the embodiment's (camera_node)"),
    Param("image_topics", "str[]", ["auto"], "image topic per view; 'auto' = /camera/<name>/image_raw "
          "(remap with --ros-args -r)"),
    Param("sync_tolerance", float, 0.01, "max stamp difference (s) between views of one observation", min=0.0),
    Param("joint_states_topic", str, contract.JOINT_STATES_TOPIC, "robot joint states attached to observations"),
    Param("future_tolerance", float, 0.5, "drop frames stamped more than this (s) ahead of the node clock",
          min=0.0),
    Param("clock_jump", float, 1.0, "a reference frame this much (s) older than the last published "
          "observation resets the stamp order (source restarted) once 3 frames in a row confirm the "
          "new clock; until then such frames are dropped (far_past)", min=0.0),
    # the policy replans a few times a second; a camera flood (200 Hz) must not become 200 Hz of
    # observations that every stage then has to read, copy and match
    Param("max_rate", float, 30.0, "publish at most this many observations per second of stamp time; "
          "frames in between are dropped (counted as decimated); 0 = every frame", min=0.0),
)

# (views by camera name, reference stamp, joint state (names, positions, stamp) or None, t0)
Emit = Callable[[dict[str, np.ndarray], int, "tuple[list[str], np.ndarray, int] | None", float], None]


def image_topics(p: dict) -> list[str]:
    names, topics = p["camera_names"], p["image_topics"]
    if topics == ["auto"]:
        return [contract.image_topic(n) for n in names]
    if len(topics) != len(names):
        raise ParamError(f"parameter 'image_topics' has {len(topics)} entries for {len(names)} cameras")
    return topics


class ViewSync:
    """Subscribes a stage to the camera topics and `/joint_states`; calls ``emit`` with each
    synchronised set of views (raw RGB, not resized)."""

    def __init__(self, stage, emit: Emit, joints, subscribe_images: bool = True, monitor_joints: bool = False):
        self.stage, self.p, self.emit = stage, stage.p, emit
        names = self.p["camera_names"]
        if not names or len(set(names)) != len(names):
            raise ParamError(f"parameter 'camera_names' must be non-empty and unique, got {names}")
        self.names = list(names)
        self.joints = joints        # the state reader: a joint state is checked where it enters the graph
        self.joint: tuple[list[str], np.ndarray, int] | None = None
        self.last_published_ns = -1
        self.frames: dict[str, deque] = {n: deque(maxlen=10) for n in names}
        self.open_refs: dict[int, None] = {}  # reference stamps still waiting for partner views
        self.tol_ns = int(round(self.p["sync_tolerance"] * 1e9))
        self.future_ns = int(round(self.p["future_tolerance"] * 1e9))
        self.jump_ns = int(round(self.p["clock_jump"] * 1e9))
        self.back = BackJump(self.jump_ns)
        self.min_gap_ns = int(1e9 / self.p["max_rate"]) if self.p["max_rate"] > 0 else 0
        # camera_node attaches whatever joint state there is (none is allowed); policy_node needs one
        stage.subscribe(tr.JOINT_STATE, self.p["joint_states_topic"], self.on_joint, tr.qos_sensor(),
                        monitored=monitor_joints)
        if subscribe_images:
            for name, topic in zip(names, image_topics(self.p)):
                stage.subscribe(tr.IMAGE, topic, lambda msg, n=name: self.on_image(n, msg), tr.qos_sensor())

    def on_joint(self, msg) -> None:
        names, pos = list(msg.name), np.array(msg.position, dtype=np.float64)
        try:
            self.joints(names, pos, np.array(msg.velocity, dtype=np.float64))
        except Exception:
            # counted by the subscription's safe wrapper; until a good state comes, observations
            # carry none, so no stage acts on a state that is wrong or stale
            self.joint = None
            raise
        self.joint = (names, pos, tr.stamp_ns(msg.header.stamp))

    def publish(self, views: dict[str, np.ndarray], stamp_ns: int, t0: float) -> None:
        self.last_published_ns = stamp_ns  # first: a view that fails to convert is not retried forever
        self.emit(views, stamp_ns, self.joint, t0)

    def on_image(self, name: str, msg) -> None:
        t0 = time.monotonic()
        stamp = tr.stamp_ns(msg.header.stamp)
        ahead = stamp - self.stage.now_ns()
        if ahead > self.future_ns:
            self.stage.reject("future", f"{name} frame stamped {ahead / 1e9:.3f} s ahead of this node's clock "
                              f"(tolerance {self.p['future_tolerance']} s): camera clock wrong or not "
                              "synchronised", error=False)
            return
        img = tr.image_array(msg, self.p["max_image_pixels"])  # Rejected (counted) if malformed
        check_min_size(img.shape[1], img.shape[0], self.p["min_image_size"])
        ref = self.names[0]
        if name == ref and 0 <= self.last_published_ns and stamp <= self.last_published_ns:
            behind = self.last_published_ns - stamp
            if behind <= self.jump_ns:
                self.back.reset()
                self.stage.reject("stale", f"{name} frame {behind / 1e9:.3f} s older than the last published "
                                  "observation (out of order or repeated)", error=False)
                return
            if not self.back.offer(stamp):  # a stray old frame, or the first of a new clock
                self.stage.reject("far_past", f"{name} frame stamped {behind / 1e9:.3f} s before the last "
                                  f"published observation: not used unless {self.back.confirm} frames in a row "
                                  "confirm a new clock", error=False)
                return
            self.stage.reject("clock_jump", f"{name} stamps went back by {behind / 1e9:.3f} s (source "
                              "restarted or clock reset): resynchronising on the new clock", error=False)
            for f in self.frames.values():
                f.clear()
            self.open_refs.clear()
            self.last_published_ns = -1
        elif name == ref:
            self.back.reset()
        self.frames[name].append((stamp, img))
        if name == ref:
            self.open_refs[stamp] = None
        self._try_publish(t0)
        self._give_up_unpaired()

    def _nearest(self, other: str, stamp: int):
        return min(self.frames[other], key=lambda f: abs(f[0] - stamp), default=None)

    def _try_publish(self, t0: float) -> None:
        ref = self.names[0]
        for ref_stamp, ref_img in reversed(self.frames[ref]):
            if ref_stamp <= self.last_published_ns:
                return
            chosen = {ref: ref_img}
            for other in self.names[1:]:
                best = self._nearest(other, ref_stamp)
                if best is None or abs(best[0] - ref_stamp) > self.tol_ns:
                    break
                chosen[other] = best[1]
            if len(chosen) == len(self.frames):
                self.open_refs.pop(ref_stamp, None)
                if 0 <= self.last_published_ns and ref_stamp - self.last_published_ns < self.min_gap_ns:
                    # keep-last at max_rate: this set is dropped, a later frame will be the newest
                    self.stage.reject("decimated", f"{ref} frame {ref_stamp} within 1/max_rate of the last "
                                      f"published observation (max_rate {self.p['max_rate']} Hz)", error=False)
                    return
                self.publish(chosen, ref_stamp, t0)
                return

    def _give_up_unpaired(self) -> None:
        """Count reference frames that can no longer be paired: a newer one was published, or every
        other view already has frames past the tolerance window (views arrive in stamp order)."""
        names = self.names
        kept = {s for s, _ in self.frames[names[0]]}
        for s in list(self.open_refs):
            past = all(self.frames[o] and self.frames[o][-1][0] > s + self.tol_ns for o in names[1:])
            if s not in kept or s <= self.last_published_ns or past:
                del self.open_refs[s]
                gaps = [(o, self._nearest(o, s)) for o in names[1:]]
                why = ", ".join(f"{o} nearest {'none' if b is None else f'{abs(b[0] - s) / 1e6:.1f} ms'}"
                                for o, b in gaps)
                self.stage.reject("skew", f"{names[0]} frame {s} has no partner view within sync_tolerance "
                                  f"{self.p['sync_tolerance'] * 1e3:.1f} ms ({why})", error=False)
