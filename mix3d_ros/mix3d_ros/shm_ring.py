"""Rings of slots in POSIX shared memory for large messages between processes on one host.

No ROS here: `mix3d_ros.shm_link` puts a ring under a topic. A writer owns one segment
(``multiprocessing.shared_memory``) of ``slots`` slots and fills them oldest first; a reader is
told (by a small DDS message, a `Ref`) which slot holds which message and either copies it out
(`ShmReader.read`) or takes a view of it in place (`ShmReader.view`).

Torn data is impossible by construction (a seqlock per slot): the writer makes the slot's
generation odd before it writes and even (a new value) after; a copying reader checks that the
generation equals the one in its `Ref` before and after its copy, and reports `Overwritten`
otherwise. A slot is rewritten only after ``slots - 1`` newer messages, so a reader that keeps up
never loses one; one that lags gets counted drops, never wrong bytes.

A view cannot be checked after the fact, so it pins its slot (`mix3d_ros.shm_pins`: a lock on
the slot's byte that the kernel keeps and drops when the reader dies) and then re-checks the
generation; the writer skips pinned slots. When every slot is pinned the writer neither waits
nor overwrites: it moves to a fresh segment (counted in ``full_rings``), and the old one lives
on, unlinked, for as long as readers map it (the kernel frees it with the last mapping).

A `Ref` comes from the network, so a reader opens only what a writer of this host could have made
and reads only inside the layout its header describes, checked once per segment; per message
only arithmetic (`mix3d_ros.shm_validate`; a refusal is a `BadRef`).

Segments are named ``mix3d_<pid>_<tag>_<n>`` and unlinked by `ShmWriter.close` (normal exit).
A writer that was SIGKILLed cannot clean up, so every new writer first unlinks the segments of
dead pids (`sweep_stale_segments`): after a kill and a restart nothing is left in /dev/shm.
The resource tracker of ``multiprocessing`` is bypassed on purpose (Python 3.11 registers every
attach, and its tracker unlinks a segment when any attaching process exits; it also dies with a
killed process group).
"""
from __future__ import annotations

import mmap
import os
import re
import struct
from collections import OrderedDict
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np

from mix3d_ros.shm_pins import Pins, SlotView, claim, pinned, unlock
from mix3d_ros.shm_validate import (MAGIC, PREFIX, SEG_FORMAT, SEG_HEADER, SHM_DIR, SLOT_HEADER,  # noqa: F401
                                    VERSION, BadRef, Layout, ShmError, check_name, open_segment)

_NAME = re.compile(rf"^{PREFIX}(\d+)_")


class Overwritten(RuntimeError):
    """The slot was rewritten before (or while) the reader copied it: a counted drop."""


@dataclass(frozen=True)
class Ref:
    """Where one message lies; what the DDS side of a link carries."""
    segment: str
    slot: int
    offset: int
    size: int
    sequence: int
    generation: int
    pid: int


def host_id() -> str:
    """The kernel's boot id: equal for processes that can share /dev/shm (same kernel)."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return os.uname().nodename


def _untrack(shm: shared_memory.SharedMemory) -> None:
    try:
        resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001 - see module doc
    except Exception:  # noqa: BLE001 - not registered
        pass


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale_segments(shm_dir: Path = SHM_DIR) -> list[str]:
    """Unlink the mix3d segments whose writer process is gone; returns their names."""
    removed = []
    for path in shm_dir.glob(f"{PREFIX}*"):
        m = _NAME.match(path.name)
        if m and not pid_alive(int(m.group(1))):
            try:
                path.unlink()
                removed.append(path.name)
            except OSError:
                pass
    return removed


def _tag(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", text).strip("_")[:80] or "link"


class ShmWriter:
    """One publisher's ring. `write(size, fill)` puts a message in the oldest slot no reader pins
    and returns its `Ref`; the segment is replaced by a new one when a message is larger than a
    slot, or when readers pin every slot."""

    def __init__(self, tag: str, slots: int = 8, min_capacity: int = 1 << 16):
        if slots < 2:
            raise ValueError(f"a ring needs at least 2 slots, got {slots}")
        self.tag, self.slots, self.min_capacity = _tag(tag), slots, min_capacity
        self.pid = os.getpid()
        self.shm: shared_memory.SharedMemory | None = None
        self.capacity = 0
        self.sequence = 0
        self.full_rings = 0               # times every slot was pinned and a new segment was taken
        self._written = [-1] * slots      # per slot, the sequence it last held (-1: never written)
        self._n = 0
        self.swept = sweep_stale_segments()

    def _slot_offset(self, slot: int) -> int:
        return SEG_HEADER + slot * (SLOT_HEADER + self.capacity)

    def _grow(self, size: int) -> None:
        capacity = max(self.min_capacity, 1 << max(0, (size - 1).bit_length()))
        old = self.shm
        name = f"{PREFIX}{self.pid}_{self.tag}_{self._n}"
        self._n += 1
        shm = shared_memory.SharedMemory(name=name, create=True, size=SEG_HEADER + self.slots * (SLOT_HEADER + capacity))
        _untrack(shm)
        struct.pack_into(SEG_FORMAT, shm.buf, 0, MAGIC, VERSION, self.slots, capacity)
        self.shm, self.capacity = shm, capacity
        self._written = [-1] * self.slots
        if old is not None:  # readers that mapped it keep their mapping; the name goes now
            _close(old, unlink=True)

    def _claim(self) -> int | None:
        """Lock the oldest slot that no reader pins for rewriting; None when all are pinned."""
        for slot in sorted(range(self.slots), key=self._written.__getitem__):
            if claim(self.shm._fd, slot):  # noqa: SLF001 - the segment's descriptor carries the locks
                return slot
        return None

    def write(self, size: int, fill) -> Ref:
        """``fill(memoryview of size bytes)`` writes the payload straight into the slot."""
        if self.shm is None or size > self.capacity:
            self._grow(size)
        slot = self._claim()
        if slot is None:
            # Every slot is pinned by views still alive: waiting could block the publisher
            # forever (a reader may keep a message as long as it likes) and overwriting would
            # change bytes under those views, so the views keep the old segment and we go on in
            # a fresh one (no Ref names it yet, so no reader can pin it).
            self.full_rings += 1
            self._grow(max(size, self.capacity))
            slot = self._claim()
            if slot is None:
                raise ShmError(f"no slot of the fresh segment {self.shm.name} could be locked")
        off = self._slot_offset(slot)
        buf = self.shm.buf
        try:
            gen = struct.unpack_from("Q", buf, off)[0]
            struct.pack_into("Q", buf, off, gen + 1)              # odd: being written
            fill(buf[off + SLOT_HEADER: off + SLOT_HEADER + size])
            gen += 2
            struct.pack_into("QQQ", buf, off, gen, size, self.sequence)  # even: complete
        finally:
            unlock(self.shm._fd, slot)  # noqa: SLF001
        self._written[slot] = self.sequence
        ref = Ref(self.shm.name, slot, off + SLOT_HEADER, size, self.sequence, gen, self.pid)
        self.sequence += 1
        return ref

    def pinned_slots(self) -> list[int]:
        """The slots of the current segment that readers hold views of."""
        if self.shm is None:
            return []
        return [s for s in range(self.slots) if pinned(self.shm._fd, s)]  # noqa: SLF001

    def close(self) -> None:
        if self.shm is not None:
            _close(self.shm, unlink=True)
            self.shm = None


def _close(shm: shared_memory.SharedMemory, unlink: bool) -> None:
    try:
        shm.close()
    except BufferError:
        # Arrays still use the writer's mapping (one a ``fill`` kept): the mmap object lives on
        # in their buffer exports and is unmapped with the last of them. The descriptor, and
        # with it any lock, goes now; leaving these to SharedMemory.__del__ would only retry the
        # close (an unraisable BufferError) and leak the descriptor.
        shm._buf = shm._mmap = None  # noqa: SLF001
        if shm._fd >= 0:  # noqa: SLF001
            os.close(shm._fd)  # noqa: SLF001
            shm._fd = -1  # noqa: SLF001
    if unlink:  # not shm.unlink(): it would tell the resource tracker, which never knew the name
        try:
            shared_memory._posixshmem.shm_unlink(shm._name)  # noqa: SLF001
        except FileNotFoundError:
            pass


class _ReadOnlySegment:
    """A reader's mapping of a writer's segment: opened read-only and mapped ``PROT_READ``, so no
    reader can change a ring's bytes. A view's arrays are read-only to numpy, but torch (and
    anything else given the raw pointer) ignores that flag: with a writable mapping, one node's
    in-place op on a tensor it was handed would silently rewrite the message under every other
    reader of the topic. With this mapping it faults in that node instead. What is opened, and
    the header's layout, are checked first (`mix3d_ros.shm_validate`)."""

    def __init__(self, name: str, pid: int):
        check_name(name, pid)
        self.fd, size = open_segment(name)
        self.pid = pid
        try:
            self.mapping = mmap.mmap(self.fd, size, access=mmap.ACCESS_READ)
        except (OSError, ValueError) as exc:  # e.g. an empty file: a writer that died creating it
            os.close(self.fd)
            raise BadRef(f"shared-memory segment {name} cannot be mapped: {exc}") from exc
        self.buf = memoryview(self.mapping)  # read-only, as the mapping is
        try:
            self.layout = Layout.parse(name, self.buf, size)
        except BadRef:
            self.close()
            raise

    def check(self, ref: Ref) -> None:
        """The reference names one slot's payload of this ring (arithmetic only: per message)."""
        if ref.pid != self.pid:
            raise BadRef(f"segment {ref.segment} does not belong to publisher pid {ref.pid}")
        self.layout.check(ref.segment, ref.slot, ref.offset, ref.size)

    def close(self) -> None:
        try:
            self.buf.release()
            self.mapping.close()
        except BufferError:
            # Arrays still use the mapping (views, even the one being freed right now when a
            # view's last array goes): it lives on in their buffer exports and is unmapped with
            # the last of them. The descriptor, and with it any lock, goes now.
            pass
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class ShmReader:
    """Reads messages out of the rings of one or more writers (segments attached on demand,
    mapped read-only): copies (`read`) or pinned views (`view`). One thread calls `read` / `view`;
    the pins of views may be released from any thread (by the garbage collector)."""

    def __init__(self, max_segments: int = 4):
        self._segments: OrderedDict[str, _ReadOnlySegment] = OrderedDict()
        self.max_segments = max_segments
        self._closed = False
        self.pins = Pins(on_last=self._unpinned)

    def _segment(self, ref: Ref) -> _ReadOnlySegment:
        """The checked mapping of ``ref``'s segment (opened once), the reference checked against it:
        `BadRef` if either is not what a writer of this host made."""
        name = ref.segment
        shm = self._segments.get(name)
        if shm is None:
            shm = _ReadOnlySegment(name, ref.pid)
            self._segments[name] = shm
            self._closed = False
            # closing a segment's descriptor would drop its pins: only unpinned ones are evicted
            held = self.pins.segments()
            for old in [n for n in self._segments if n not in held and n != name]:
                if len(self._segments) <= self.max_segments:
                    break
                self._detach(old)
        self._segments.move_to_end(name)
        shm.check(ref)
        return shm

    def _detach(self, name: str) -> None:
        self._segments.pop(name).close()

    def _unpinned(self, name: str) -> None:
        """The last pin of segment ``name`` went; after `close` that closes the segment too."""
        if self._closed and name in self._segments:
            self._detach(name)

    def read(self, ref: Ref) -> np.ndarray:
        """The payload as a private uint8 array (copied), or `Overwritten` / `ShmError` (`BadRef`)."""
        buf = self._segment(ref).buf
        head = ref.offset - SLOT_HEADER
        if struct.unpack_from("Q", buf, head)[0] != ref.generation:
            raise Overwritten(f"slot {ref.slot} of {ref.segment} was rewritten before it was read "
                              f"(message {ref.sequence}; the reader lags the ring)")
        out = np.empty(ref.size, np.uint8)
        out[:] = np.frombuffer(buf, np.uint8, ref.size, ref.offset)
        gen, size, seq = struct.unpack_from("QQQ", buf, head)
        if gen != ref.generation or size != ref.size or seq != ref.sequence:
            raise Overwritten(f"slot {ref.slot} of {ref.segment} was rewritten while it was read "
                              f"(message {ref.sequence})")
        return out

    def view(self, ref: Ref) -> SlotView:
        """The payload in place, pinned (see `SlotView`): no copy. `Overwritten` if the slot no
        longer holds the message (the reader lags the ring) or is being rewritten, `ShmError` if
        the segment is gone, `BadRef` if the reference is not one a writer of this host made."""
        shm = self._segment(ref)
        head = ref.offset - SLOT_HEADER

        def still_valid() -> bool:
            return struct.unpack_from("QQQ", shm.buf, head) == (ref.generation, ref.size, ref.sequence)

        if not self.pins.hold(ref.segment, shm.fd, ref.slot, still_valid):
            raise Overwritten(f"slot {ref.slot} of {ref.segment} was rewritten before it was viewed "
                              f"(message {ref.sequence}; the reader lags the ring)")
        # a read-only memoryview of its own, owned by the array: it goes with the view's last array
        array = np.frombuffer(memoryview(shm.mapping), np.uint8, ref.size, ref.offset)
        return SlotView(array, self.pins, ref.segment, ref.slot)

    def close(self) -> None:
        """Detaches every segment, except those that views still pin: they go with their last pin."""
        self._closed = True
        held = self.pins.segments()
        for name in [n for n in self._segments if n not in held]:
            self._detach(name)
