"""Episode splitting for the recorder: serialized messages in, one bag directory per episode out.

No rclpy here (the ROS side is ``recorder_node``), so the rules can be tested without a graph:

- ``/mix3d/episode`` START opens a bag ``out_dir/<episode_id>`` (a ``_1``, ``_2`` suffix when that
  directory exists already; ``episode_NNNN`` when the event has no id) with task, instruction and
  seed in its metadata; END writes success and steps and closes it.  A START while an episode is
  open closes the open one first (its metadata then has no success: the episode never ended).
- Messages outside an episode are not recorded, except:
  * the latest ``/mix3d/instruction`` and the latest message of every ``camera_info`` topic are
    kept and written right after the START event (stamped with the START receive time), so every
    bag is self-contained.  A kept instruction that differs from the START event's own
    instruction is stale (the new one is on its way) and is not written;
  * pre-roll: the latest message of every other topic (not action chunks or executed actions,
    which would be the previous episode's) received at most ``preroll_s`` before START is written with its own
    receive time, because a robot publishes the reset observation just before the START event
    and that observation is step 0 of the episode.
  Every other message outside an episode is counted per topic (``dropped_outside``) and
  reported when the recorder stops.
- Durable (transient local) events can be delivered again after a re-subscription; an event whose
  bytes were seen before is ignored.
- A message byte-identical to the last one written on its topic is a re-publication, not a new
  one (a lockstep sim re-sends the observation it waits on when the policy is slow): it is not
  written again, and counted per topic (``repeats``), so a bag holds each observation once.
- ``split=False``: one bag for the whole session, events recorded like any other topic.
- Every bag's metadata carries ``embodiment``, the recorded robot (default the WidowX).

The executor serves ready subscriptions in its own order, not in arrival order, so under load an
END callback can run before the callbacks of images received earlier.  ``ReorderBuffer`` holds
every message for ``window`` seconds and releases them sorted by receive time, so episode
boundaries and the bag's log-time order follow the true arrival order.
"""
from __future__ import annotations

import hashlib
import heapq
import itertools
import logging
import re
import time
from collections import Counter
from pathlib import Path

from rosbags.interfaces import Qos

from mix3d_core import contract
from mix3d_core.data.bag_writer import BagWriterConfig, EpisodeBagWriter
from mix3d_core.contract import EPISODE_EVENT, WIDOWX, Embodiment, mix3d_typestore

logger = logging.getLogger(__name__)

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def _is_kept_between_episodes(topic: str) -> bool:
    return topic == contract.INSTRUCTION_TOPIC or topic.endswith("/camera_info")


def _is_preroll(topic: str) -> bool:
    return topic not in (contract.ACTION_TOPIC, contract.EXECUTED_ACTION_TOPIC, contract.EPISODE_TOPIC) and \
        not _is_kept_between_episodes(topic)


class ReorderBuffer:
    """Messages sorted by receive time; ``pop_until(t)`` releases those received at or before t."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, str, str, bytes]] = []
        self._seq = itertools.count()       # ties keep callback order

    def push(self, t_ns: int, topic: str, msgtype: str, data: bytes) -> None:
        heapq.heappush(self._heap, (int(t_ns), next(self._seq), topic, msgtype, data))

    def pop_until(self, t_ns: int | None = None):
        """Yield ``(topic, msgtype, data, t_ns)`` in receive order; everything when ``t_ns`` is None."""
        while self._heap and (t_ns is None or self._heap[0][0] <= t_ns):
            t, _, topic, msgtype, data = heapq.heappop(self._heap)
            yield topic, msgtype, data, t

    def __len__(self) -> int:
        return len(self._heap)


class EpisodeRecorder:
    """Routes ``(topic, msgtype, cdr, t_ns)`` to the bag of the current episode."""

    def __init__(self, out_dir: str | Path, cfg: BagWriterConfig | None = None, split: bool = True,
                 preroll_s: float = 0.5, embodiment: Embodiment = WIDOWX) -> None:
        if preroll_s < 0:
            raise ValueError(f"preroll_s must be >= 0, got {preroll_s}")
        self.preroll_ns = int(preroll_s * 1e9)
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise NotADirectoryError(f"recorder output {self.out_dir} exists and is not a directory")
        self.cfg = cfg or BagWriterConfig()
        self.embodiment = embodiment
        self.split = split
        self.writer: EpisodeBagWriter | None = None
        self.qos: dict[str, list[Qos]] = {}                 # topic -> offered profiles (for new bags)
        self.kept: dict[str, tuple[str, bytes]] = {}        # topic -> (msgtype, cdr) between episodes
        self.latest: dict[str, tuple[str, bytes, int]] = {}  # pre-roll candidates outside episodes
        self.dropped_outside: Counter[str] = Counter()
        self.written: Counter[str] = Counter()              # messages written, all bags
        self.repeats: Counter[str] = Counter()              # re-publications not written again
        self._last: dict[str, bytes] = {}                   # topic -> last message written
        self.bags: list[Path] = []
        self._seen_events: set[bytes] = set()
        self._in_bag: set[tuple[str, str]] = set()
        self._ts = mix3d_typestore()
        if not split:
            self._open(time.strftime("session_%Y%m%d_%H%M%S"))

    # -- routing ----------------------------------------------------------------------------
    def set_qos(self, topic: str, offered: list[Qos]) -> None:
        self.qos[topic] = list(offered)

    def on_message(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None:
        if self.split and topic == contract.EPISODE_TOPIC and msgtype == EPISODE_EVENT:
            self._on_event(data, t_ns)
            return
        if _is_kept_between_episodes(topic):
            self.kept[topic] = (msgtype, data)
        if self.writer is not None:
            self._write(topic, msgtype, data, t_ns)
        elif not _is_kept_between_episodes(topic):
            self.dropped_outside[topic] += 1
            if _is_preroll(topic):
                self.latest[topic] = (msgtype, data, t_ns)

    def _write(self, topic: str, msgtype: str, data: bytes, t_ns: int) -> None:
        assert self.writer is not None
        if self._last.get(topic) == data:  # same header stamp, same payload: sent twice
            self.repeats[topic] += 1
            return
        self._last[topic] = data
        if (topic, msgtype) not in self._in_bag:   # first message: register with its QoS
            self.writer.add_topic(topic, msgtype, self.qos.get(topic))
            self._in_bag.add((topic, msgtype))
        self.writer.write(topic, msgtype, data, t_ns)
        self.written[topic] += 1

    def _on_event(self, data: bytes, t_ns: int) -> None:
        key = hashlib.sha1(data).digest()
        if key in self._seen_events:
            logger.debug("ignoring a re-delivered episode event")
            return
        self._seen_events.add(key)
        try:
            ev = self._ts.deserialize_cdr(data, EPISODE_EVENT)
        except Exception as exc:  # noqa: BLE001 - a bad event must not stop the recording
            logger.error("unparsable %s on %s (%d bytes): %s", EPISODE_EVENT, contract.EPISODE_TOPIC, len(data), exc)
            return
        if ev.event == contract.EVENT_START:
            self._start(ev, data, t_ns)
        elif ev.event == contract.EVENT_END:
            self._end(ev, data, t_ns)
        elif self.writer is not None:
            self._write(contract.EPISODE_TOPIC, EPISODE_EVENT, data, t_ns)
        else:
            self.dropped_outside[contract.EPISODE_TOPIC] += 1

    def _start(self, ev, data: bytes, t_ns: int) -> None:
        if self.writer is not None:
            logger.warning("episode %r started while %s is open: closing it without an END event",
                           ev.episode_id, self.writer.episode_id)
            self._close()
        self._open(self._episode_name(ev.episode_id))
        assert self.writer is not None
        self.writer.meta.update(task=ev.task, instruction=ev.instruction, seed=str(int(ev.seed)))
        for topic, (msgtype, pre, t_pre) in sorted(self.latest.items(), key=lambda kv: kv[1][2]):
            if t_pre >= t_ns - self.preroll_ns:
                self._write(topic, msgtype, pre, t_pre)
                self.dropped_outside[topic] -= 1
        self.latest.clear()
        self._write(contract.EPISODE_TOPIC, EPISODE_EVENT, data, t_ns)
        for topic, (msgtype, kept) in sorted(self.kept.items()):
            if topic == contract.INSTRUCTION_TOPIC and ev.instruction and \
                    self._ts.deserialize_cdr(kept, contract.STRING).data != ev.instruction:
                continue
            self._write(topic, msgtype, kept, t_ns)

    def _end(self, ev, data: bytes, t_ns: int) -> None:
        if self.writer is None:
            logger.warning("END of episode %r without an open episode: ignored", ev.episode_id)
            self.dropped_outside[contract.EPISODE_TOPIC] += 1
            return
        self._write(contract.EPISODE_TOPIC, EPISODE_EVENT, data, t_ns)
        self.writer.meta.update(success=str(bool(ev.success)).lower(), steps=str(int(ev.steps)))
        self._close()

    # -- bag lifecycle ----------------------------------------------------------------------
    def _episode_name(self, episode_id: str) -> str:
        base = _UNSAFE.sub("_", episode_id).strip("._") or f"episode_{len(self.bags):04d}"
        name, n = base, 0
        while (self.out_dir / name).exists():
            n += 1
            name = f"{base}_{n}"
        return name

    def _open(self, name: str) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)   # only once there is something to write
        self.writer = EpisodeBagWriter(self.out_dir, name, self.cfg, embodiment=self.embodiment)
        self._in_bag = set()
        self.bags.append(self.writer.path)
        logger.info("recording episode bag %s", self.writer.path)

    def _close(self) -> None:
        if self.writer is not None:
            writer, self.writer = self.writer, None
            path = writer.close()
            logger.info("closed bag %s (%d bytes)", path, writer.bytes_written)
        self._last.clear()

    def flush(self) -> None:
        """Write out the chunk in progress (called on a wall-clock timer by the node)."""
        if self.writer is not None:
            self.writer.flush()

    @property
    def recording(self) -> bool:
        return self.writer is not None

    def close(self) -> None:
        """Close the open bag (summary + metadata.yaml) and report what was not recorded."""
        self._close()
        dropped = {t: n for t, n in self.dropped_outside.items() if n > 0}
        if dropped:
            logger.info("not recorded (outside any episode): %s", dropped)
        if self.repeats:
            logger.info("not recorded twice (re-published, byte-identical): %s", dict(self.repeats))
