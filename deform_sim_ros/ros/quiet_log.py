"""Warnings and errors rate-limited per cause, every occurrence counted for /diagnostics.

A node on a 1 kHz path that logs each bad sample floods its console (a stream of malformed
poses is a thousand lines a second) and hides the one line that matters. :class:`QuietLog`
wraps a node's logger: each message carries a *cause* (a short stable key such as
``bad_pose`` or ``rejected_jump``); the first occurrence of a cause is logged at once, then at
most one line per cause per ``period_s`` (default 1 s), each saying how many of that cause were
not logged since the previous line. Every occurrence is counted; :meth:`QuietLog.diagnostics`
gives the counts as ``/diagnostics`` key/values (``warnings.<cause>``, ``errors.<cause>``), so
nothing is lost by being quiet.

    self.log = QuietLog(self.get_logger())
    self.log.warning("rejected_jump", f"/operator/pose rejected (jump): ...")
    values.update(self.log.diagnostics())

Thread-safe (subscription callbacks and rate loops log from several threads). ROS-free apart
from the logger it is given (anything with ``warning`` / ``error`` / ``info`` methods).
"""
from __future__ import annotations

import threading
import time
from typing import Callable

DEFAULT_PERIOD_S = 1.0


class QuietLog:
    """Per-cause rate limit (≤ 1 line per ``period_s`` and cause) and per-cause counts."""

    def __init__(self, logger, period_s: float = DEFAULT_PERIOD_S, clock: Callable[[], float] = time.monotonic):
        if not period_s >= 0.0:
            raise ValueError(f"period_s: got {period_s!r}; allowed: a number ≥ 0 s")
        self._logger = logger
        self.period_s = float(period_s)
        self._clock = clock
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}       # (level, cause) → occurrences
        self._last: dict[tuple[str, str], float] = {}       # (level, cause) → time of the last line
        self._held: dict[tuple[str, str], int] = {}         # (level, cause) → not logged since

    def _emit(self, level: str, cause: str, text: str) -> bool:
        key = (level, cause)
        now = self._clock()
        with self._lock:
            self._counts[key] = self._counts.get(key, 0) + 1
            last = self._last.get(key)
            if last is not None and now - last < self.period_s:
                self._held[key] = self._held.get(key, 0) + 1
                return False
            held = self._held.pop(key, 0)
            self._last[key] = now
        if held:
            text += f" [{held} more of this ({cause}) in the last {now - last:.1f} s, counted in /diagnostics]"
        getattr(self._logger, level)(text)
        return True

    def warning(self, cause: str, text: str) -> bool:
        """Log ``text`` as a warning unless ``cause`` was logged less than ``period_s`` ago;
        count it either way. Returns whether a line was written."""
        return self._emit("warning", cause, text)

    def error(self, cause: str, text: str) -> bool:
        """As :meth:`warning`, at error level."""
        return self._emit("error", cause, text)

    def info(self, cause: str, text: str) -> bool:
        """As :meth:`warning`, at info level (for events that are expected but may repeat)."""
        return self._emit("info", cause, text)

    def count(self, cause: str, level: str | None = None) -> int:
        """Occurrences of ``cause`` (at ``level``, or at all levels)."""
        with self._lock:
            return sum(n for (lv, c), n in self._counts.items() if c == cause and level in (None, lv))

    def diagnostics(self) -> dict[str, int]:
        """``{"warnings.<cause>": n, "errors.<cause>": n, ...}`` for every cause seen so far."""
        plural = {"warning": "warnings", "error": "errors", "info": "notices"}
        with self._lock:
            return {f"{plural[lv]}.{c}": n for (lv, c), n in sorted(self._counts.items())}
