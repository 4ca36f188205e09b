"""Rings of slots in POSIX shared memory for large messages between processes on one host.

No ROS here: `mix3d_ros.shm_link` puts a ring under a topic. A writer owns one segment
(``multiprocessing.shared_memory``) of ``slots`` slots and fills them in turn; a reader is told
(by a small DDS message, a `Ref`) which slot holds which message and copies it out.

Torn data is impossible by construction (a seqlock per slot): the writer makes the slot's
generation odd before it writes and even (a new value) after; a reader checks that the
generation equals the one in its `Ref` before and after its copy, and reports `Overwritten`
otherwise. A slot is rewritten only after ``slots - 1`` newer messages, so a reader that keeps up
never loses one; one that lags gets counted drops, never wrong bytes.

Segments are named ``mix3d_<pid>_<tag>_<n>`` and unlinked by `ShmWriter.close` (normal exit).
A writer that was SIGKILLed cannot clean up, so every new writer first unlinks the segments of
dead pids (`sweep_stale_segments`): after a kill and a restart nothing is left in /dev/shm.
The resource tracker of ``multiprocessing`` is bypassed on purpose (Python 3.11 registers every
attach, and its tracker unlinks a segment when any attaching process exits; it also dies with a
killed process group).
"""
from __future__ import annotations

import os
import re
import struct
from collections import OrderedDict
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory
from pathlib import Path

import numpy as np

SHM_DIR = Path("/dev/shm")
PREFIX = "mix3d_"
_SEG_HEADER = 64                      # magic, version, slots, capacity
_SLOT_HEADER = 64                     # generation, size, sequence (cache line, so payloads align)
_MAGIC, _VERSION = b"MIX3DSHM", 1
_NAME = re.compile(rf"^{PREFIX}(\d+)_")


class ShmError(RuntimeError):
    """Shared memory cannot serve this link (segment missing: another host or container)."""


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
    """One publisher's ring. `write(size, fill)` puts a message in the next slot and returns its
    `Ref`; the segment grows (a new one) when a message is larger than a slot."""

    def __init__(self, tag: str, slots: int = 8, min_capacity: int = 1 << 16):
        if slots < 2:
            raise ValueError(f"a ring needs at least 2 slots, got {slots}")
        self.tag, self.slots, self.min_capacity = _tag(tag), slots, min_capacity
        self.pid = os.getpid()
        self.shm: shared_memory.SharedMemory | None = None
        self.capacity = 0
        self.sequence = 0
        self._n = 0
        self.swept = sweep_stale_segments()

    def _slot_offset(self, slot: int) -> int:
        return _SEG_HEADER + slot * (_SLOT_HEADER + self.capacity)

    def _grow(self, size: int) -> None:
        capacity = max(self.min_capacity, 1 << max(0, (size - 1).bit_length()))
        old = self.shm
        name = f"{PREFIX}{self.pid}_{self.tag}_{self._n}"
        self._n += 1
        shm = shared_memory.SharedMemory(name=name, create=True, size=_SEG_HEADER + self.slots * (_SLOT_HEADER + capacity))
        _untrack(shm)
        struct.pack_into("8sIIQ", shm.buf, 0, _MAGIC, _VERSION, self.slots, capacity)
        self.shm, self.capacity = shm, capacity
        if old is not None:  # readers that mapped it keep their mapping; the name goes now
            _close(old, unlink=True)

    def write(self, size: int, fill) -> Ref:
        """``fill(memoryview of size bytes)`` writes the payload straight into the slot."""
        if self.shm is None or size > self.capacity:
            self._grow(size)
        slot = self.sequence % self.slots
        off = self._slot_offset(slot)
        buf = self.shm.buf
        gen = struct.unpack_from("Q", buf, off)[0]
        struct.pack_into("Q", buf, off, gen + 1)              # odd: being written
        fill(buf[off + _SLOT_HEADER: off + _SLOT_HEADER + size])
        gen += 2
        struct.pack_into("QQQ", buf, off, gen, size, self.sequence)  # even: complete
        ref = Ref(self.shm.name, slot, off + _SLOT_HEADER, size, self.sequence, gen, self.pid)
        self.sequence += 1
        return ref

    def close(self) -> None:
        if self.shm is not None:
            _close(self.shm, unlink=True)
            self.shm = None


def _close(shm: shared_memory.SharedMemory, unlink: bool) -> None:
    try:
        shm.close()
    except BufferError:  # a view is still exported; the mapping goes with the process
        pass
    if unlink:  # not shm.unlink(): it would tell the resource tracker, which never knew the name
        try:
            shared_memory._posixshmem.shm_unlink(shm._name)  # noqa: SLF001
        except FileNotFoundError:
            pass


class ShmReader:
    """Copies messages out of the rings of one or more writers (segments attached on demand)."""

    def __init__(self, max_segments: int = 4):
        self._segments: OrderedDict[str, shared_memory.SharedMemory] = OrderedDict()
        self.max_segments = max_segments

    def _segment(self, name: str) -> shared_memory.SharedMemory:
        shm = self._segments.get(name)
        if shm is None:
            try:
                shm = shared_memory.SharedMemory(name=name)
            except FileNotFoundError as exc:
                raise ShmError(f"shared-memory segment {name} not found (a publisher on another host "
                               "or in a container without this /dev/shm, or it was replaced)") from exc
            _untrack(shm)
            magic = struct.unpack_from("8s", shm.buf, 0)[0]
            if magic != _MAGIC:
                _close(shm, unlink=False)
                raise ShmError(f"shared-memory segment {name} is not a mix3d ring")
            self._segments[name] = shm
            while len(self._segments) > self.max_segments:
                _close(self._segments.popitem(last=False)[1], unlink=False)
        self._segments.move_to_end(name)
        return shm

    def read(self, ref: Ref) -> np.ndarray:
        """The payload as a private uint8 array (copied), or `Overwritten` / `ShmError`."""
        buf = self._segment(ref.segment).buf
        head = ref.offset - _SLOT_HEADER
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

    def close(self) -> None:
        for shm in self._segments.values():
            _close(shm, unlink=False)
        self._segments.clear()
