"""Reader pins on the slots of a shared-memory ring (`mix3d_ros.shm_ring`), for zero-copy reads.

A reader that hands on a view of a slot, not a copy, needs the writer to leave that slot alone
while the view lives. A pin is a byte-range lock on the segment's file, one byte per slot
(Linux open-file-description locks, ``F_OFD_SETLK``): a reader holds a shared lock on byte
``slot`` while it holds views of it; the writer takes the exclusive lock on that byte, without
waiting, for as long as it rewrites the slot, and a slot it cannot lock is pinned: it writes
another one.

Why locks the kernel keeps and not a pin counter in the segment's bytes:
- CPython has no atomic read-modify-write and no memory fence on shared memory. "Reader stores
  its pin, then re-reads the generation" against "writer stores an odd generation, then reads
  the pins" is Dekker's pattern: it needs a store-load fence on both sides, and x86's own
  memory model (a store may wait in the store buffer behind a later load) lets both sides miss
  each other, so the writer would rewrite a slot a reader believes it holds. The kernel
  serialises lock calls on one file under its own lock, which orders them and the memory
  accesses around them on any architecture.
- A SIGKILLed reader cannot unpin. The kernel drops an open file description's locks when its
  last descriptor closes, which process exit does, kill included: a dead reader's pins are gone
  at once, with no pid bookkeeping and no pid-reuse hazard. (A forked child inherits the
  descriptor and so keeps its parent's pins until it exits too.)
- Locks of one open file description merge: a second lock of the same byte by the same reader
  is no second pin, and one unlock drops both. `Pins` therefore counts a reader's views per
  slot and locks the byte once, unlocking when the count returns to zero.

Cost: one ``fcntl`` call to pin, one to unpin, two per write (claim, release): microseconds.
"""
from __future__ import annotations

import errno
import fcntl
import os
import struct
import threading
import weakref
from collections import deque
from collections.abc import Callable
from functools import partial

import numpy as np

_FLOCK = "hhqqi4x"    # struct flock on 64-bit Linux: type, whence, start, len, pid (0 for OFD locks)


def _lock(fd: int, kind: int, slot: int) -> bool:
    """Set lock ``kind`` on byte ``slot`` of ``fd``'s file without waiting; False if another open
    file description holds a conflicting lock."""
    try:
        fcntl.fcntl(fd, fcntl.F_OFD_SETLK, struct.pack(_FLOCK, kind, os.SEEK_SET, slot, 1, 0))
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            return False
        raise
    return True


def claim(fd: int, slot: int) -> bool:
    """The writer's exclusive hold of a slot it is about to rewrite; False: a reader pins it."""
    return _lock(fd, fcntl.F_WRLCK, slot)


def unlock(fd: int, slot: int) -> None:
    _lock(fd, fcntl.F_UNLCK, slot)


def pinned(fd: int, slot: int) -> bool:
    """Whether another open file description (a reader) holds a lock on the slot's byte."""
    got = fcntl.fcntl(fd, fcntl.F_OFD_GETLK, struct.pack(_FLOCK, fcntl.F_WRLCK, os.SEEK_SET, slot, 1, 0))
    return struct.unpack(_FLOCK, got)[0] != fcntl.F_UNLCK


class Pins:
    """One reader's pins: per (segment, slot), how many live views hold it and the descriptor
    whose shared lock on the slot's byte pins it.

    Views are released by `weakref.finalize`, i.e. whenever their last array is freed: in
    any thread, and possibly in the middle of `hold` in this very thread (a collection triggered
    by an allocation). A release that finds this table busy in its own thread is queued and done
    when the busy section ends, so a count is never changed under `hold`'s feet."""

    def __init__(self, on_last: Callable[[str], None] = lambda segment: None):
        self._lock = threading.RLock()
        self._depth = 0                   # > 0: this thread is inside a section (RLock is reentrant)
        self._deferred: deque[tuple[str, int]] = deque()
        self._held: dict[tuple[str, int], tuple[int, int]] = {}   # key -> (views, fd)
        self._on_last = on_last           # a segment's last pin went (its owner may close it now)

    def _enter(self) -> None:
        self._lock.acquire()
        self._depth += 1

    def _leave(self) -> None:
        try:
            while self._deferred:
                self._drop(self._deferred.popleft())
        finally:
            self._depth -= 1
            self._lock.release()

    def _drop(self, key: tuple[str, int]) -> None:
        views, fd = self._held[key]
        if views > 1:
            self._held[key] = (views - 1, fd)
            return
        del self._held[key]
        try:
            unlock(fd, key[1])
        except OSError:   # the descriptor is gone (interpreter exit): so is the lock
            pass
        if not any(k[0] == key[0] for k in self._held):
            self._on_last(key[0])

    def hold(self, segment: str, fd: int, slot: int, still_valid: Callable[[], bool]) -> bool:
        """Pin ``slot`` and then check ``still_valid()`` (the slot still holds the message the
        reader was told of); False, and no pin, if the writer is rewriting it or has."""
        key = (segment, slot)
        self._enter()
        try:
            views = self._held.get(key, (0, fd))[0]
            if not views and not _lock(fd, fcntl.F_RDLCK, slot):
                return False                    # the writer holds it: rewriting it right now
            # The re-check after pinning (the seqlock's half that closes the race): the writer
            # may have rewritten the slot between the message's Ref and the pin; from the pin on
            # it cannot, so a generation that still matches stays valid as long as the pin.
            valid = False
            try:
                valid = still_valid()
            finally:
                if not valid and not views:     # no pin without the message (or if the check raised)
                    unlock(fd, slot)
            if not valid:
                return False
            self._held[key] = (views + 1, fd)
            return True
        finally:
            self._leave()

    def release(self, segment: str, slot: int) -> None:
        """One view of the slot is gone (called by `SlotView`'s finalizer)."""
        with self._lock:
            self._deferred.append((segment, slot))
            if self._depth:           # inside this thread's own section: done when it ends
                return
            self._enter()
            self._leave()

    def segments(self) -> set[str]:
        with self._lock:
            return {k[0] for k in self._held}


class SlotView:
    """A pinned slot: ``array`` is a read-only uint8 numpy view of its payload, valid while the
    pin is held. The pin goes when `close` is called (or the ``with`` block ends) or, if neither
    happens, when ``array`` and every array made from it have been freed: numpy views keep their
    base alive, so a message parsed out of ``array`` pins the slot for exactly as long as any of
    its arrays lives. After an explicit `close` the bytes under arrays still alive may change."""

    def __init__(self, array: np.ndarray, pins: Pins, segment: str, slot: int):
        self.array = array
        self._finalizer = weakref.finalize(array, partial(pins.release, segment, slot))

    @property
    def held(self) -> bool:
        return self._finalizer.alive

    def close(self) -> None:
        self._finalizer()

    def __enter__(self) -> SlotView:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
