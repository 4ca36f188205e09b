"""Stamp gating: every stage works only on inputs of one recent observation.

All internal messages carry the stamp of the observation they were computed from. A stage
tracks the newest observation stamp it has seen (`StampGate`) and drops inputs older than
`max_age` relative to it ("stale"); a stage with two inputs (e.g. views + geometry tokens) pairs
them by identical stamp (`StampMatcher`) and drops an input whose partner can no longer arrive
("mismatch"). Pure Python, no ROS.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

from mix3d_ros.input_guard import Rejected

# a new clock needs this many frames in a row on it before a node follows it (see BackJump)
CLOCK_JUMP_CONFIRM = 3


class BackJump:
    """Tells a stray old frame from a clock that really went back.

    A frame far behind the newest one is either a source that restarted (a respawned sim starts
    its clock at 0, NTP stepped the clock) or a stray: a replayed bag, a driver's buffered frame,
    a forged message stamped an hour ago. Acting on a stray would publish a chunk for a world long
    gone, and following it as a new clock would call every real frame after it "future" or make
    the node follow whoever sent it. A restarted source keeps publishing on its new clock, a stray
    does not: the jump is followed only once `confirm` frames in a row agree on the new clock (each
    no further than `spread_ns` after the one before; re-sent frames of one stamp count), and the
    frames before that are dropped (`far_past`).
    """

    def __init__(self, spread_ns: int, confirm: int = CLOCK_JUMP_CONFIRM):
        if confirm < 1 or spread_ns < 0:
            raise ValueError(f"BackJump needs confirm >= 1 and spread_ns >= 0, got {confirm}, {spread_ns}")
        self.spread_ns, self.confirm = int(spread_ns), int(confirm)
        self._run: list[int] = []

    def reset(self) -> None:
        """A frame on the current clock arrived: the frames held so far were strays."""
        self._run.clear()

    def offer(self, stamp_ns: int) -> bool:
        """A frame far behind the newest: True when it confirms a new clock (follow it now)."""
        stamp_ns = int(stamp_ns)
        if self._run and not self._run[-1] <= stamp_ns <= self._run[-1] + self.spread_ns:
            self._run.clear()
        self._run.append(stamp_ns)
        if len(self._run) < self.confirm:
            return False
        self._run.clear()
        return True


class StampGate:
    """Reject stamps older than ``max_age_s`` relative to the newest observation seen."""

    def __init__(self, max_age_s: float, jump_s: float | None = None):
        if not max_age_s > 0:
            raise ValueError(f"max_age_s must be > 0, got {max_age_s}")
        self.max_age_ns = int(round(max_age_s * 1e9))
        # further back than this is a new clock, not a late observation (see observe)
        self.jump_ns = int(round((jump_s if jump_s is not None else max(2 * max_age_s, 2.0)) * 1e9))
        self.newest_ns: int | None = None
        self.epoch = 0  # bumped when the clock jumps back, so matchers forget the old clock
        self.back = BackJump(self.jump_ns)

    def observe(self, stamp_ns: int) -> int:
        """Track the newest observation; returns how far (ns) the clock jumped back, else 0.

        Observations older than the newest by more than ``jump_s`` are not late work: their source
        restarted (a respawned sim restarts its clock at 0) or its clock was reset. Following the
        new clock is the only way not to call everything after it stale, forever; but only once
        `BackJump` confirms it: until then such an observation raises `Rejected` ("far_past"), so
        no stage acts on it.
        """
        stamp_ns = int(stamp_ns)
        if self.newest_ns is None or self.newest_ns - stamp_ns <= self.jump_ns:
            self.back.reset()
            if self.newest_ns is None or stamp_ns > self.newest_ns:
                self.newest_ns = stamp_ns
            return 0
        behind = self.newest_ns - stamp_ns
        if not self.back.offer(stamp_ns):
            raise Rejected("far_past", f"observation stamped {behind / 1e9:.3f} s before the newest one: "
                           f"not acted on (a new clock is followed after {self.back.confirm} frames on it)")
        self.newest_ns = stamp_ns
        self.epoch += 1
        return behind

    def age_ns(self, stamp_ns: int) -> int:
        return 0 if self.newest_ns is None else self.newest_ns - int(stamp_ns)

    def is_stale(self, stamp_ns: int) -> bool:
        return self.age_ns(stamp_ns) > self.max_age_ns


class StampMatcher:
    """Pair items of several named streams that carry the same stamp.

    ``add(stream, stamp, item)`` returns ``(matched, drops)``: ``matched`` is ``{stream: item}``
    when every stream now has an item with that stamp (those items leave the buffer), else None;
    ``drops`` lists ``(stream, stamp, reason)`` for items given up on: "stale" (older than the
    gate allows) or "mismatch" (every other stream has moved past its stamp without it).
    ``keep_unmatched``: streams whose items are context, not work (e.g. observations buffered so
    a later geometry message can find its views) -- evicting them is not reported as a drop.
    """

    def __init__(self, streams: tuple[str, ...], gate: StampGate, capacity: int = 8,
                 keep_unmatched: tuple[str, ...] = ()):
        if len(streams) < 2 or len(set(streams)) != len(streams):
            raise ValueError(f"StampMatcher needs >= 2 distinct streams, got {streams}")
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        unknown = set(keep_unmatched) - set(streams)
        if unknown:
            raise ValueError(f"keep_unmatched names unknown streams {sorted(unknown)}")
        self.streams = streams
        self.gate = gate
        self.capacity = capacity
        self.quiet = set(keep_unmatched)
        self.buf: dict[str, OrderedDict[int, Any]] = {s: OrderedDict() for s in streams}
        self.newest: dict[str, int | None] = dict.fromkeys(streams)
        self._epoch = gate.epoch

    def add(self, stream: str, stamp_ns: int, item: Any) -> tuple[dict[str, Any] | None, list[tuple[str, int, str]]]:
        if stream not in self.buf:
            raise KeyError(f"unknown stream {stream!r}; streams are {self.streams}")
        stamp_ns = int(stamp_ns)
        drops: list[tuple[str, int, str]] = []
        if self._epoch != self.gate.epoch:  # the clock jumped back: nothing buffered can match now
            self._epoch = self.gate.epoch
            for b in self.buf.values():
                b.clear()
            self.newest = dict.fromkeys(self.streams)
        if self.gate.is_stale(stamp_ns):
            if stream not in self.quiet:
                drops.append((stream, stamp_ns, "stale"))
            return None, drops + self._prune()
        if self.newest[stream] is None or stamp_ns > self.newest[stream]:
            self.newest[stream] = stamp_ns
        self.buf[stream][stamp_ns] = item
        matched = None
        if all(stamp_ns in b for b in self.buf.values()):
            matched = {s: b.pop(stamp_ns) for s, b in self.buf.items()}
        return matched, drops + self._prune()

    def _prune(self) -> list[tuple[str, int, str]]:
        drops = []
        for s, b in self.buf.items():
            others = [self.newest[o] for o in self.streams if o != s]
            for stamp in list(b):
                if self.gate.is_stale(stamp):
                    reason = "stale"
                elif all(n is not None and n > stamp for n in others) and \
                        not any(stamp in self.buf[o] for o in self.streams if o != s):
                    # all partners are past this stamp and none holds it: it can never match
                    reason = "mismatch"
                elif len(b) > self.capacity:
                    reason = "stale"
                else:
                    continue
                del b[stamp]
                if s not in self.quiet:
                    drops.append((s, stamp, reason))
        return drops

    def pending(self, stream: str) -> int:
        return len(self.buf[stream])
