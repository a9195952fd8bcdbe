"""Fixed-size ring buffers of samples with percentiles, for /diagnostics.

``append`` is O(1) and allocation-free (called from 1 kHz loops); ``percentile`` copies the
window and is meant for the ~1 Hz diagnostics thread. Not locked: a reader may see a sample
being overwritten, which a percentile over thousands of samples does not notice.
"""
from __future__ import annotations

import numpy as np


class Ring:
    """The last ``size`` float samples."""

    __slots__ = ("_buf", "_n", "size")

    def __init__(self, size: int = 4096) -> None:
        self.size = int(size)
        self._buf = np.zeros(self.size)
        self._n = 0

    def append(self, x: float) -> None:
        self._buf[self._n % self.size] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, self.size)

    @property
    def total(self) -> int:
        """Samples appended since creation (not only those still in the window)."""
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: len(self)].copy()

    def percentile(self, q, default: float = float("nan")):
        """``numpy.percentile`` of the window (q in 0–100, scalar or sequence); ``default`` if empty."""
        v = self.values()
        if not len(v):
            return default if np.isscalar(q) else np.full(len(q), default)
        return np.percentile(v, q)

    def max(self, default: float = float("nan")) -> float:
        v = self.values()
        return float(v.max()) if len(v) else default
