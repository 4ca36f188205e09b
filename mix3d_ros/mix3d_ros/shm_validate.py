"""What a reader of the shared-memory rings (`mix3d_ros.shm_ring`) checks before it reads a byte.

A `Ref` arrives by DDS, and any process on the domain can publish one: its segment name, slot,
offset and size are claims, not facts. A reader therefore opens only what a `ShmWriter` of this
host could have created and reads only inside the mapping it got:

- The name has the writers' form ``mix3d_<pid>_<tag>_<n>`` (so no path separator, no ``..``, no
  other program's segment) and its pid is the `Ref`'s publisher pid.
- The file is opened ``O_NOFOLLOW`` (a symlink is refused, not followed), ``O_NONBLOCK`` (a FIFO
  cannot block the opening thread) and must be a regular file by ``fstat`` of the descriptor it
  got (no race between the check and the open).
- The segment's header (magic, version, slots, capacity) must describe a ring that fits in the
  file: a truncated or foreign file is refused once, at open, and never mapped past its end.
- Per message, only arithmetic on that checked layout: the slot exists, the offset is exactly
  its payload's start and the size fits in a slot. Opened segments are cached by the reader, so
  the name and file checks run once per segment, not per message.
- Inside a slot, the table of large arrays (`mix3d_ros.shm_link`) is checked against the
  payload's length before any of it is sliced.

Every refusal is a `BadRef` (a `ShmError`), which a link counts as ``bad_message`` (the cause
/diagnostics counts for any input that is not what its type promises; the log line says which
check refused it): a forged or corrupt reference is one dropped message, never a crash, a hang
or a fall back to DDS.
"""
from __future__ import annotations

import os
import re
import stat
import struct
from dataclasses import dataclass
from pathlib import Path

SHM_DIR = Path("/dev/shm")
PREFIX = "mix3d_"
SEG_HEADER = 64                       # magic, version, slots, capacity
SLOT_HEADER = 64                      # generation, size, sequence (cache line, so payloads align)
MAGIC, VERSION = b"MIX3DSHM", 1
SEG_FORMAT = "8sIIQ"
# what ShmWriter names its segments (its tag keeps only [A-Za-z0-9_]); NAME_MAX is 255
SEGMENT_NAME = re.compile(rf"{PREFIX}(\d{{1,10}})_[A-Za-z0-9_]{{1,80}}_(\d{{1,19}})")
MAX_SLOTS = 1 << 16
PID_MAX = 1 << 22                     # Linux's PID_MAX_LIMIT: larger is no pid (os.kill overflows)
_OPEN_FLAGS = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
# slot table of a payload: [u64 skeleton size][u32 n] then n x (u32 walk index, u64 offset, u64 size)
TABLE_HEAD, TABLE_ENTRY = 12, 20


class ShmError(RuntimeError):
    """Shared memory cannot serve this link (segment missing: another host or container)."""


class BadRef(ShmError):
    """A reference (or the segment it names) that no writer of this host produced: refused."""

    cause = "bad_message"


def check_name(name: str, pid: int) -> None:
    """``name`` is a writer's segment name (see the module doc) whose pid is ``pid``."""
    m = SEGMENT_NAME.fullmatch(name)
    if m is None:
        raise BadRef(f"segment name {name[:120]!r} is not a mix3d ring's ({PREFIX}<pid>_<tag>_<n>)")
    if not 0 < pid <= PID_MAX or int(m.group(1)) != pid:
        raise BadRef(f"segment {name} does not belong to publisher pid {pid}")


def open_segment(name: str) -> tuple[int, int]:
    """A read-only descriptor of regular file ``SHM_DIR/name`` and its size; never follows a link
    and never blocks. `ShmError` if it does not exist, `BadRef` if it is not a regular file."""
    try:
        fd = os.open(SHM_DIR / name, _OPEN_FLAGS)
    except FileNotFoundError as exc:
        raise ShmError(f"shared-memory segment {name} not found (a publisher on another host "
                       "or in a container without this /dev/shm, or it was replaced)") from exc
    except OSError as exc:   # ELOOP: a symlink; EACCES, ENXIO, ...
        raise BadRef(f"shared-memory segment {name} cannot be opened: {exc.strerror}") from exc
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise BadRef(f"shared-memory segment {name} is not a regular file (mode {stat.filemode(st.st_mode)})")
    return fd, st.st_size


@dataclass(frozen=True)
class Layout:
    """A segment's ring as its header describes it, checked to fit in the file."""
    slots: int
    capacity: int

    @classmethod
    def parse(cls, name: str, buf, size: int) -> Layout:
        if size < SEG_HEADER:
            raise BadRef(f"shared-memory segment {name} is not a mix3d ring ({size} bytes)")
        magic, version, slots, capacity = struct.unpack_from(SEG_FORMAT, buf, 0)
        if magic != MAGIC or version != VERSION:
            raise BadRef(f"shared-memory segment {name} is not a mix3d ring (magic {magic!r}, version {version})")
        if not 2 <= slots <= MAX_SLOTS or capacity < 1:
            raise BadRef(f"shared-memory segment {name} has a corrupt header ({slots} slots of {capacity} bytes)")
        need = SEG_HEADER + slots * (SLOT_HEADER + capacity)
        if need > size:
            raise BadRef(f"shared-memory segment {name} is truncated: its {slots} slots of {capacity} "
                         f"bytes need {need} bytes, the file has {size}")
        return cls(slots, capacity)

    def slot_offset(self, slot: int) -> int:
        return SEG_HEADER + slot * (SLOT_HEADER + self.capacity)

    def check(self, name: str, slot: int, offset: int, size: int) -> None:
        """A reference's slot, offset and size name one slot's payload of this ring."""
        if (0 <= slot < self.slots and 0 <= size <= self.capacity
                and offset == SEG_HEADER + SLOT_HEADER + slot * (SLOT_HEADER + self.capacity)):
            return   # the per-message path: arithmetic only
        if not 0 <= slot < self.slots:
            raise BadRef(f"slot {slot} of {name} does not exist (the ring has {self.slots})")
        if offset != self.slot_offset(slot) + SLOT_HEADER:
            raise BadRef(f"offset {offset} is not the payload of slot {slot} of {name}")
        if not 0 <= size <= self.capacity:
            raise BadRef(f"size {size} exceeds the {self.capacity}-byte slots of {name}")


def slot_table(payload) -> tuple[int, int, dict[int, tuple[int, int]]]:
    """The table at the start of a slot's payload, checked against the payload's length:
    (table bytes, skeleton bytes, {walk index: (offset, size)} of the large arrays)."""
    length = len(payload)
    if length < TABLE_HEAD:
        raise BadRef(f"a {length}-byte payload has no slot table")
    n_skel, n = struct.unpack_from("<QI", payload, 0)
    table = TABLE_HEAD + TABLE_ENTRY * n
    if table + n_skel > length:
        raise BadRef(f"slot table ({n} arrays) and skeleton ({n_skel} bytes) exceed the {length}-byte payload")
    entries = {}
    for j in range(n):
        k, off, size = struct.unpack_from("<IQQ", payload, TABLE_HEAD + TABLE_ENTRY * j)
        if off < table + n_skel or off + size > length:
            raise BadRef(f"array {k} at {off} (+{size} bytes) lies outside the {length}-byte payload")
        if k in entries:
            raise BadRef(f"array {k} is listed twice in the slot table")
        entries[k] = (off, size)
    return table, n_skel, entries
