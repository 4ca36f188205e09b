"""One topic, two transports: shared memory between processes on one host, DDS otherwise.

A `LinkPublisher` on topic T serialises each message (rosbags CDR) straight into a slot of its
shared-memory ring (`mix3d_ros.shm_ring`) and publishes only a small `mix3d_msgs/ShmRef` on
``T/shm`` for the readers there (messages under 1 MB go by DDS: as fast at that size); it
publishes the whole message on T itself only when T has subscribers that do not read ``T/shm`` (a reader on another host, `ros2 bag record`,
`mix3d record --extra-topics`, any plain node). A `LinkSubscription` in ``auto`` mode listens on
both (so plain publishers, e.g. a user's own driver or a bag replay, reach it too) and delivers
each stamp once; the first reference it cannot use (another kernel's boot id, or a segment its
/dev/shm does not have: a container without the host's /dev/shm) makes it leave ``T/shm`` for
good, with a log line, and the publisher then sends it T over DDS. ``shm`` and ``dds`` force one
transport on either side.

What a reader gets is the same rosbags message either way. By default its arrays are numpy views
of a private copy of the payload; with ``views=True`` (opt-in) they are read-only views of the
slot itself, no copy on the reading side: the slot stays pinned, and the publisher writes around
it, for as long as any array of the message lives (`mix3d_ros.shm_pins`), so a callback may keep
messages as long as it likes. Keeping more than the ring's slots makes the publisher move to a
new segment while the old one lives on under those arrays: memory, as copies would take, but
shared with every reader. A message overwritten in the ring before the reader copied (or pinned)
it is a counted drop (``overwritten``), never torn data; a publisher that died leaves references
to a segment that is gone: the reader reports the link as stale (``stale_link``).
"""
from __future__ import annotations

import dataclasses
import logging
import struct
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import Any

import numpy as np

from mix3d_core.contract import SHM_REF, header, stamp_ns
from mix3d_ros import transport as tr
from mix3d_ros.shm_ring import Overwritten, Ref, ShmError, ShmReader, ShmWriter, host_id, pid_alive
from mix3d_ros.shm_validate import TABLE_ENTRY, TABLE_HEAD, BadRef, slot_table

logger = logging.getLogger(__name__)

MODES = ("auto", "shm", "dds")
SHM_SUFFIX = "/shm"


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ValueError(f"transport must be one of {MODES}, got {mode!r}")
    return mode


# A slot holds the message in two parts: its CDR with every large byte array emptied (small,
# serialised by rosbags), then those arrays' bytes, each 64-byte aligned, so every byte of a
# payload is copied once on each side (rosbags' own CDR serialiser is ~4x slower than a memcpy
# for byte arrays). Layout: [u64 skeleton size][u32 n][n x (u32 walk index, u64 offset, u64 size)]
# [skeleton CDR] then the arrays.
_BIG = 4096          # byte arrays at least this large travel outside the CDR
_ALIGN = 64


def _walk(msg: Any, visit) -> Any:
    """A copy of the message tree in which ``visit(array)`` replaced every uint8 array (in field
    order, depth first); other values are kept as they are."""
    if isinstance(msg, np.ndarray):
        return visit(msg) if msg.dtype == np.uint8 else msg
    if isinstance(msg, list):
        return [_walk(m, visit) for m in msg]
    if dataclasses.is_dataclass(msg):
        return dataclasses.replace(msg, **{f.name: _walk(getattr(msg, f.name), visit)
                                           for f in dataclasses.fields(msg) if f.name != "__msgtype__"})
    return msg


def _byte_array_bytes(msg: Any) -> int:
    """Bytes in the message's uint8 arrays, without copying the tree as `_walk` does (this runs
    on every auto-mode publish)."""
    if isinstance(msg, np.ndarray):
        return msg.nbytes if msg.dtype == np.uint8 else 0
    if isinstance(msg, list):
        return sum(_byte_array_bytes(m) for m in msg)
    if dataclasses.is_dataclass(msg):
        return sum(_byte_array_bytes(getattr(msg, f.name)) for f in dataclasses.fields(msg) if f.name != "__msgtype__")
    return 0


def _aligned(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _serialize_into(msg: Any, typename: str, writer: ShmWriter) -> Ref:
    """Write ``msg`` into the writer's next slot (see the layout above) and return its `Ref`."""
    big: list[tuple[int, np.ndarray]] = []
    index = [0]

    def take(a: np.ndarray) -> np.ndarray:
        k = index[0]
        index[0] += 1
        if a.nbytes >= _BIG:
            big.append((k, a))
            return a[:0]
        return a

    skeleton = tr.serialize(_walk(msg, take), typename)
    table = TABLE_HEAD + TABLE_ENTRY * len(big)
    offsets, pos = [], _aligned(table + len(skeleton))
    for _, a in big:
        offsets.append(pos)
        pos = _aligned(pos + a.nbytes)

    def fill(view: memoryview) -> None:
        struct.pack_into("<QI", view, 0, len(skeleton), len(big))
        for j, ((k, a), off) in enumerate(zip(big, offsets)):
            struct.pack_into("<IQQ", view, TABLE_HEAD + TABLE_ENTRY * j, k, off, a.nbytes)
        view[table: table + len(skeleton)] = skeleton
        for (_, a), off in zip(big, offsets):
            np.frombuffer(view, np.uint8, a.nbytes, off)[:] = a.reshape(-1)

    return writer.write(pos, fill)


def _parse_slot(payload: np.ndarray, typename: str) -> Any:
    """The message in a slot's payload, a private copy or a pinned view (its arrays are views of
    ``payload`` either way); `BadRef` if its table does not fit the payload."""
    table, n_skel, entries = slot_table(payload)
    skeleton = tr.deserialize(payload[table: table + n_skel], typename)
    index = [0]

    def put(a: np.ndarray) -> np.ndarray:
        k = index[0]
        index[0] += 1
        if k in entries:
            off, size = entries[k]
            return payload[off: off + size]
        return a

    return _walk(skeleton, put)


class LinkPublisher:
    """A publisher of one large internal topic (see the module doc for what goes where)."""

    # Below this many payload bytes a DDS hop is as fast as the ShmRef's own trip (measured:
    # 150 KB image 0.75 ms by DDS, 0.97 ms by shared memory), so `auto` sends small messages by DDS.
    MIN_SHM_BYTES = 1 << 20

    def __init__(self, node, typename: str, topic: str, qos, mode: str = "auto", slots: int = 8):
        self.node, self.typename, self.mode = node, typename, check_mode(mode)
        self.topic = node.resolve_topic_name(topic)
        self.dds = tr.RawPublisher(node, typename, topic, qos)
        self.refs = None if mode == "dds" else tr.RawPublisher(node, SHM_REF, topic + SHM_SUFFIX, qos)
        self.ring = None if mode == "dds" else ShmWriter(self.topic, slots=slots)
        self._host = host_id()
        self.sent = {"shm": 0, "dds": 0}
        self._plain_only, self._plain_checked = 0, -1.0

    def plain_only_subscribers(self) -> int:
        """Subscriptions on T of nodes that do not also read T/shm (checked at most every 0.5 s)."""
        now = time.monotonic()
        if now - self._plain_checked > 0.5:
            self._plain_checked = now
            try:
                shm_nodes = {(e.node_name, e.node_namespace)
                             for e in self.node.get_subscriptions_info_by_topic(self.topic + SHM_SUFFIX)}
                self._plain_only = sum(1 for e in self.node.get_subscriptions_info_by_topic(self.topic)
                                       if (e.node_name, e.node_namespace) not in shm_nodes)
            except Exception:  # noqa: BLE001 - graph queries fail while shutting down
                self._plain_only = self.dds.get_subscription_count()
        return self._plain_only

    def publish(self, msg: Any) -> None:
        if self.mode == "auto" and _byte_array_bytes(msg) < self.MIN_SHM_BYTES:
            self.dds.publish(msg)   # every reader listens on T too
            self.sent["dds"] += 1
            return
        if self.ring is not None and (self.mode == "shm" or self.refs.get_subscription_count() > 0):
            ref = _serialize_into(msg, self.typename, self.ring)
            self.refs.publish(tr.msg_type(SHM_REF)(
                header=header(stamp_ns(msg.header.stamp)), message_type=self.typename, host=self._host,
                segment=ref.segment, publisher_pid=ref.pid, slot=ref.slot, offset=ref.offset, size=ref.size,
                sequence=ref.sequence, generation=ref.generation))
            self.sent["shm"] += 1
        if self.mode == "dds" or (self.mode == "auto" and self.dds.get_subscription_count() > 0
                                  and self.plain_only_subscribers() > 0):
            self.dds.publish(msg)
            self.sent["dds"] += 1

    def get_subscription_count(self) -> int:
        return self.dds.get_subscription_count() + (self.refs.get_subscription_count() if self.refs else 0)

    def destroy(self) -> None:
        if self.ring is not None:
            self.ring.close()
        self.dds.destroy()
        if self.refs is not None:
            self.refs.destroy()


class LinkSubscription:
    """The reading side; ``callback`` gets the message, ``on_drop(cause, detail)`` every loss.

    Nothing a message does leaves these callbacks: a reference that names what no writer of this
    host made (`mix3d_ros.shm_validate`) is a ``bad_message`` drop ("bad shared-memory reference"),
    an unparsable message goes to ``on_error`` (default: ``bad_message``), an exception out of
    ``callback`` is ``error``.
    ``dropped`` counts every cause."""

    # publishers whose sequence a reader follows (count_gaps); forged pids cannot grow it further
    MAX_PUBLISHERS = 64

    def __init__(self, node, typename: str, topic: str, callback: Callable[[Any], None], qos,
                 mode: str = "auto", on_error: Callable[[Exception, bytes], None] | None = None,
                 on_drop: Callable[[str, str], None] | None = None, count_gaps: bool = False,
                 event_callbacks=None, views: bool = False):
        self.node, self.typename, self.topic, self.qos = node, typename, topic, qos
        self.mode = check_mode(mode)
        self.views = views   # zero-copy: messages whose arrays pin their slot (see the module doc)
        self.callback, self.on_error = callback, on_error
        self.on_drop = on_drop or (lambda cause, detail: logger.warning("%s: %s", cause, detail))
        self.dropped: Counter[str] = Counter()
        self.reader = ShmReader()
        self._host = host_id()
        self.received = {"shm": 0, "dds": 0}
        # a reader that wants every message (not only the newest) also reports the references
        # DDS never delivered (a gap in a publisher's sequence) as drops, cause "missed"
        self.count_gaps, self._last_seq = count_gaps, {}
        # stamps delivered per path: a message that came both ways is delivered once (a stamp seen
        # again on the same path is a new message, e.g. a source that re-sends)
        self._recent: dict[str, deque[int]] = {"shm": deque(maxlen=32), "dds": deque(maxlen=32)}
        self._shm_sub = None if mode == "dds" else tr.raw_subscription(
            node, SHM_REF, topic + SHM_SUFFIX, self._on_ref, qos, on_error=self._bad, on_drop=self.drop)
        self._dds_sub = None if mode == "shm" else tr.raw_subscription(
            node, typename, topic, self._on_plain, qos, on_error=self._bad, on_drop=self.drop,
            event_callbacks=event_callbacks)

    def drop(self, cause: str, detail: str) -> None:
        self.dropped[cause] += 1
        self.on_drop(cause, detail)

    def _bad(self, exc: Exception, raw: bytes) -> None:
        """An unparsable message: ``on_error``'s, else a ``bad_message`` drop."""
        if self.on_error is None:
            return self.drop("bad_message", f"{self.topic}: {type(exc).__name__}: {exc}")
        self.dropped["bad_message"] += 1
        self.on_error(exc, raw)

    def _deliver(self, msg: Any, path: str) -> None:
        stamp = stamp_ns(msg.header.stamp)
        other = self._recent["dds" if path == "shm" else "shm"]
        if stamp in other:
            other.remove(stamp)
            return
        self._recent[path].append(stamp)
        self.received[path] += 1
        self.callback(msg)

    def _on_plain(self, msg) -> None:
        self._deliver(msg, "dds")

    def _fall_back(self, why: str) -> None:
        logger.warning("%s: shared memory unusable (%s); using DDS for this link from now on", self.topic, why)
        self.node.destroy_subscription(self._shm_sub)
        self._shm_sub = None

    def _follow(self, ref: Ref) -> None:
        """Note the publisher's sequence (a reference that names a real slot): gaps are "missed"."""
        last = self._last_seq.pop(ref.pid, None)
        self._last_seq[ref.pid] = ref.sequence
        if len(self._last_seq) > self.MAX_PUBLISHERS:
            del self._last_seq[next(iter(self._last_seq))]
        if self.count_gaps and last is not None and ref.sequence > last + 1:
            self.drop("missed", f"{self.topic}: {ref.sequence - last - 1} messages never reached this reader")

    def _on_ref(self, ref_msg) -> None:
        if self._shm_sub is None:  # switched to DDS while this message waited
            return
        if ref_msg.message_type != self.typename:
            return self.drop("bad_message", f"{self.topic}{SHM_SUFFIX} carries {ref_msg.message_type}, expected {self.typename}")
        ref = Ref(ref_msg.segment, int(ref_msg.slot), int(ref_msg.offset), int(ref_msg.size),
                  int(ref_msg.sequence), int(ref_msg.generation), int(ref_msg.publisher_pid))
        if ref_msg.host != self._host:
            if self.mode == "auto":
                return self._fall_back(f"publisher on another host (boot id {ref_msg.host})")
            return self.drop("shm_unavailable", f"{self.topic}: publisher on another host")
        try:
            payload = self.reader.view(ref).array if self.views else self.reader.read(ref)
        except BadRef as exc:   # before any byte was read: forged, or not from a writer of ours
            return self.drop(BadRef.cause, f"{self.topic}: bad shared-memory reference: {exc}")
        except Overwritten as exc:
            self._follow(ref)
            return self.drop("overwritten", f"{self.topic}: {exc}")
        except ShmError as exc:
            if not pid_alive(ref.pid):
                return self.drop("stale_link", f"{self.topic}: its publisher (pid {ref.pid}) is gone")
            if self.mode == "auto" and not self.received["shm"]:
                return self._fall_back(str(exc))
            return self.drop("shm_unavailable", f"{self.topic}: {exc}")
        self._follow(ref)
        try:
            msg = _parse_slot(payload, self.typename)
        except BadRef as exc:
            return self.drop(BadRef.cause, f"{self.topic}: bad shared-memory slot: {exc}")
        except Exception as exc:  # noqa: BLE001 - one unparsable message is one drop
            return self._bad(exc, bytes(payload[:64]))
        self._deliver(msg, "shm")

    def describe(self) -> str:
        """How this link's messages arrived so far, for /diagnostics: e.g. "shm views 120, dds 0"."""
        how = "views" if self.views else "copies"
        return f"shm {how} {self.received['shm']}, dds {self.received['dds']}"

    def destroy(self) -> None:
        for sub in (self._shm_sub, self._dds_sub):
            if sub is not None:
                self.node.destroy_subscription(sub)
        self.reader.close()
