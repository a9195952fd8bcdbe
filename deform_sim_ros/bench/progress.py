"""A dependency-free progress bar on stderr."""
from __future__ import annotations

import sys
import time


class Progress:
    """``with Progress(total, "sweep") as p: ... p.update(label)``; silent when ``enabled`` is False."""

    def __init__(self, total: int, title: str = "", enabled: bool = True, stream=None, width: int = 28):
        self.total, self.title, self.enabled = max(int(total), 1), title, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.width, self.done, self.t0 = width, 0, time.monotonic()
        self._last_len = 0

    def __enter__(self):
        self._draw("")
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self._draw("done" if exc[0] is None else "aborted")
            self.stream.write("\n")
            self.stream.flush()
        return False

    def update(self, label: str = "", n: int = 1) -> None:
        self.done = min(self.done + n, self.total)
        self._draw(label)

    def _draw(self, label: str) -> None:
        if not self.enabled:
            return
        frac = self.done / self.total
        fill = int(round(frac * self.width))
        el = time.monotonic() - self.t0
        eta = el / frac - el if frac > 0 else 0.0
        line = (f"\r{self.title} [{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} "
                f"{el:5.0f}s eta {eta:4.0f}s {label}")[:160]
        pad = max(0, self._last_len - len(line))
        self._last_len = len(line)
        self.stream.write(line + " " * pad)
        self.stream.flush()
