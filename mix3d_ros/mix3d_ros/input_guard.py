"""What may cross into and out of the policy nodes: checks shared by every node, no ROS.

A node must never act on, or publish, something it cannot trust: a joint state with NaN, a joint
list in another order, an instruction of 100 kB, an image whose header disagrees with its bytes,
an action chunk with inf. Each check raises `Rejected` with a `cause` (the diagnostics counter it
is counted under) and a message that says what was wrong; the node logs it (throttled per cause,
`LogThrottle`), counts it and drops the message. Nothing here imports rclpy, so the nodes, the
sim and the benchmarks share one definition of "bad input".
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from mix3d_core.contract.robots import WIDOWX
from mix3d_core.processor.state import (JOINT_NAMES, NONFINITE_INPUT, OUT_OF_LIMITS, JointMapper,  # noqa: F401
                                        Rejected)

# The WidowX-250s-like arm of the sim (its embodiment, mix3d_core.contract.WIDOWX): the default
# joint contract of the policy nodes; a real arm sets its own.
WX250S_JOINTS = WIDOWX.joint_names
WX250S_LOWER = tuple(j.lower for j in WIDOWX.joints)
WX250S_UPPER = tuple(j.upper for j in WIDOWX.joints)

# diagnostics counters of rejected inputs / outputs (see StageMonitor); a joint state is checked
# and put in the policy's order by mix3d_core's JointMapper (the one assembler of state vectors)
NONFINITE_OUTPUT, BAD_IMAGE, OVERSIZE, UNDERSIZE = "nonfinite_output", "bad_image", "oversize", "undersize"


def check_finite(array, what: str = "action chunk") -> None:
    """Raise `Rejected(nonfinite_output)` unless every value is finite (the robot boundary)."""
    a = np.asarray(array)
    if not np.all(np.isfinite(a)):
        n = int(np.size(a) - np.count_nonzero(np.isfinite(a)))
        raise Rejected(NONFINITE_OUTPUT, f"{what} has {n} non-finite values of {a.size}; not published")


def cap_instruction(text: str, max_chars: int, max_tokens: int = 0,
                    tokenize: Callable[[str], list[int]] | None = None,
                    detokenize: Callable[[list[int]], str] | None = None) -> tuple[str, str | None]:
    """(instruction to use, warning or None). Characters are cut first (cheap, and bounds the
    tokenizer's own work), then tokens when a tokenizer is given; 0 disables a cap."""
    note = []
    if max_chars and len(text) > max_chars:
        note.append(f"{len(text)} characters (cap {max_chars})")
        text = text[:max_chars]
    if max_tokens and tokenize is not None and detokenize is not None:
        ids = tokenize(text)
        if len(ids) > max_tokens:
            note.append(f"{len(ids)} tokens (cap {max_tokens})")
            text = detokenize(ids[:max_tokens])
    if not note:
        return text, None
    return text, f"instruction too long: {' and '.join(note)}; using its first part {text[:60]!r}..."


# bidirectional formatting characters (U+202E turns the rest of a line around); with the other
# Unicode format (Cf) and control (Cc) characters they carry nothing an instruction means
_KEEP_FORMAT = {"\u200c", "\u200d"}  # zero-width (non-)joiners: parts of emoji and some scripts
_SPACES = {"\t", "\n", "\r"}


def strip_control(text: str) -> tuple[str, int]:
    """(text without control and format characters, how many were removed); tabs and line breaks
    become spaces (not counted): an operator's multi-line instruction is still one sentence."""
    import unicodedata

    out, removed = [], 0
    for ch in text:
        if ch in _SPACES:
            out.append(" ")
        elif unicodedata.category(ch) in ("Cc", "Cf") and ch not in _KEEP_FORMAT:
            removed += 1
        else:
            out.append(ch)
    return "".join(out), removed


def check_min_size(width: int, height: int, min_side: int) -> None:
    """Views smaller than ``min_side`` on a side are dropped: enlarged to the policy's size, a
    thumbnail hands it a blur nobody saw (0 disables)."""
    if min_side and min(width, height) < min_side:
        raise Rejected(UNDERSIZE, f"image {width}x{height} is below the minimum of {min_side} px a side "
                                  "(parameter min_image_size)")


def check_image(width: int, height: int, step: int, channels: int, nbytes: int,
                max_pixels: int = 0) -> None:
    """An image header must describe exactly its bytes: a size mismatch is a broken driver, and
    cropping or padding it would hand the policy a picture nobody took."""
    if width <= 0 or height <= 0:
        raise Rejected(BAD_IMAGE, f"zero-size image {width}x{height}")
    if max_pixels and width * height > max_pixels:
        raise Rejected(OVERSIZE, f"image {width}x{height} has {width * height} pixels, over the cap of "
                                 f"{max_pixels} (parameter max_image_pixels)")
    if step < width * channels:
        raise Rejected(BAD_IMAGE, f"image {width}x{height}: row step {step} < width * channels "
                                  f"{width * channels}")
    if nbytes != height * step:
        raise Rejected(BAD_IMAGE, f"image {width}x{height} with step {step} needs {height * step} bytes, "
                                  f"has {nbytes}")


class LogThrottle:
    """At most one log line per cause every ``period_s``; says how many were held back.

    rclpy's own throttle is keyed by call site, so one helper logging every cause would let a
    flood of one cause hide all the others; this keys by cause instead.
    """

    def __init__(self, period_s: float = 2.0, clock: Callable[[], float] = time.monotonic):
        self.period_s, self.clock = period_s, clock
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def __call__(self, cause: str, message: str) -> str | None:
        """The line to log now (with the count held back since the last one), or None."""
        now = self.clock()
        last = self._last.get(cause)
        if last is not None and now - last < self.period_s:
            self._held[cause] = self._held.get(cause, 0) + 1
            return None
        self._last[cause] = now
        held = self._held.pop(cause, 0)
        return message + (f" [{held} more '{cause}' since the last report]" if held else "")
