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

# The WidowX-250s-like arm of the sim (sim_bridge/assets/wx250s_like.xml; a test keeps them in
# sync). They are the default joint contract of the policy nodes: a real arm sets its own.
WX250S_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate",
                 "left_finger", "right_finger")
WX250S_LOWER = (-3.14158, -1.88496, -2.14675, -3.14158, -1.74533, -3.14158, 0.015, -0.037)
WX250S_UPPER = (3.14158, 1.98968, 1.6057, 3.14158, 2.14675, 3.14158, 0.037, -0.015)

# diagnostics counters of rejected inputs / outputs (see StageMonitor)
JOINT_NAMES, NONFINITE_INPUT, OUT_OF_LIMITS = "joint_names", "nonfinite_input", "out_of_limits"
NONFINITE_OUTPUT, BAD_IMAGE, OVERSIZE = "nonfinite_output", "bad_image", "oversize"


class Rejected(ValueError):
    """An input or output that must be dropped; ``cause`` names its diagnostics counter."""

    def __init__(self, cause: str, message: str):
        super().__init__(message)
        self.cause = cause


class JointMapper:
    """A JointState (names, positions) -> positions in the policy's joint order, or `Rejected`.

    Names are matched, not positions: a driver that lists joints in another order is reordered,
    extra joints (a second arm, a pan-tilt head) are ignored, a missing one rejects the state.
    Positions must be finite and inside [lower - margin, upper + margin]: encoders slightly past
    a soft limit are normal, a position far outside is a broken driver or a unit mix-up.
    """

    def __init__(self, names: Sequence[str], lower: Sequence[float], upper: Sequence[float],
                 margin: float = 0.1):
        self.names = tuple(names)
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if not self.names or len(set(self.names)) != len(self.names):
            raise ValueError(f"joint names must be non-empty and unique, got {list(self.names)}")
        if lo.shape != (len(self.names),) or hi.shape != lo.shape:
            raise ValueError(f"{len(self.names)} joint names need as many lower and upper limits, got "
                             f"{lo.size} and {hi.size}")
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)) or margin < 0:
            raise ValueError(f"joint limits must be finite with lower <= upper and margin >= 0, got "
                             f"{lo.tolist()}, {hi.tolist()}, margin {margin}")
        self.lower, self.upper = lo - margin, hi + margin

    def __call__(self, names: Sequence[str], positions) -> np.ndarray:
        q_in = np.asarray(positions, dtype=np.float64).reshape(-1)
        names = list(names)
        if len(names) != q_in.size:
            raise Rejected(JOINT_NAMES, f"joint state has {len(names)} names for {q_in.size} positions")
        index = {n: i for i, n in enumerate(names)}
        if len(index) != len(names):
            raise Rejected(JOINT_NAMES, f"joint state names are not unique: {names}")
        missing = [n for n in self.names if n not in index]
        if missing:
            raise Rejected(JOINT_NAMES, f"joint state lacks {missing} (has {names}; the policy needs "
                                        f"{list(self.names)})")
        q = q_in[[index[n] for n in self.names]]  # [d_s] in policy order
        bad = np.nonzero(~np.isfinite(q))[0]
        if bad.size:
            raise Rejected(NONFINITE_INPUT, "joint state is not finite: " +
                           ", ".join(f"{self.names[i]}={q[i]}" for i in bad))
        out = np.nonzero((q < self.lower) | (q > self.upper))[0]
        if out.size:
            i = out[0]
            raise Rejected(OUT_OF_LIMITS, f"joint '{self.names[i]}' = {q[i]:.4g} is outside its limits "
                                          f"plus margin [{self.lower[i]:.4g}, {self.upper[i]:.4g}]"
                                          + (f" (and {out.size - 1} more)" if out.size > 1 else ""))
        return q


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
