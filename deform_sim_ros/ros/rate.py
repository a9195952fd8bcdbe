"""A thread that calls a function on an absolute schedule: tick k is due at t_start + k/rate.

Why not an rclpy timer: timers re-arm from the time they ran, so late ticks are lost (1–5 % at
1 kHz here, ~25 % with the EventsExecutor); a haptic loop must keep the exact count, so that
simulated time t_k = t0 + k·dt tracks the wall clock.

How it waits: ``time.sleep`` (clock_nanosleep on Linux, GIL released) until
``spin_window_s`` before the deadline, then a short yield-wait (``os.sched_yield``, GIL released
on every turn) to the deadline itself; the thread's timer slack is set to 1 µs where Linux allows
it. Never a pure busy-wait: a thread spinning with the GIL held would starve the executor thread
of the same process. On this 2-core VM the wake-up from a sleep is late by 0.1–1 ms at p90–p99,
so a spin window of 0.2–0.5 ms buys period jitter with CPU (see scripts/bench_ros.py).

Optionally the thread asks for real-time scheduling (SCHED_FIFO at ``realtime_priority``,
1–99; needs CAP_SYS_NICE): then other processes on a busy machine no longer delay its wake-ups.
If the request is refused the loop runs at normal priority and :attr:`RateLoop.realtime` says so.

When the callback overruns, the next ticks run back to back until the schedule is met again
(catch-up, no tick lost). If the loop falls more than ``max_lag_s`` behind (a stall: the machine
was suspended, a debugger stopped it), it re-anchors the schedule at "now" and counts the ticks it
gave up in :attr:`RateLoop.skipped`. The callback may also ask for that itself
(:meth:`RateLoop.reanchor`: the next tick is due one period after the current one ends, the
backlog is dropped), as sim_node does when its stamps would fall behind ROS time.
"""
from __future__ import annotations

import ctypes
import os
import threading
import time
from typing import Callable

from .stats import Ring

_PR_SET_TIMERSLACK = 29
_PR_SET_NAME = 15


def set_thread_name(name: str) -> bool:
    """Name the calling OS thread (Linux prctl, 15 bytes): ``top -H`` and ``/proc/<pid>/task/<tid>/comm``
    show "physics", "mesh", "diagnostics" instead of "python". True if it took effect."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def set_thread_timer_slack(ns: int = 1000) -> bool:
    """Lower the calling thread's timer slack (Linux prctl); True if it took effect."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class RateLoop:
    """Run ``callback(k)`` for k = 0, 1, 2, ... at ``rate_hz`` in a daemon thread.

    ``callback`` returns nothing; an exception stops the loop and is kept in :attr:`error`
    (``on_error`` is called with it). Statistics for diagnostics: :attr:`periods` (s between
    tick starts), :attr:`work` (s spent in the callback), :attr:`lateness` (s the tick started
    after its deadline), :attr:`ticks`, :attr:`skipped`.
    """

    def __init__(self, rate_hz: float, callback: Callable[[int], None], name: str = "rate_loop",
                 spin_window_s: float = 0.0, max_lag_s: float = 0.25, stats_window: int = 4096,
                 on_error: Callable[[BaseException], None] | None = None,
                 realtime_priority: int = 0) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz: got {rate_hz!r}; allowed: > 0 Hz")
        self.period = 1.0 / rate_hz
        self.callback = callback
        self.spin_window_s = max(0.0, float(spin_window_s))   # read at every tick: may change live
        self._max_lag_arg = float(max_lag_s)
        self.max_lag_s = max(self._max_lag_arg, 2 * self.period)
        self._new_period: float | None = None
        self._reanchor = False
        self.on_error = on_error
        self.realtime_priority = int(realtime_priority)
        self.realtime: str = "off"          # "off", "SCHED_FIFO <prio>", or why it was refused
        self.ticks = 0
        self.skipped = 0
        self.error: BaseException | None = None
        self.periods = Ring(stats_window)
        self.work = Ring(stats_window)
        self.lateness = Ring(stats_window)
        self._stop = threading.Event()
        self._wake = threading.Event()      # stop() or set_rate(): end a long wait early
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> "RateLoop":
        self._thread.start()
        return self

    def set_rate(self, rate_hz: float) -> None:
        """Run at ``rate_hz`` from now on: the schedule re-anchors at the last tick's deadline
        plus the new period (a wait under the old period ends at once)."""
        if not rate_hz > 0:
            raise ValueError(f"rate_hz: got {rate_hz!r}; allowed: > 0 Hz")
        self._new_period = 1.0 / rate_hz
        self._wake.set()

    def reanchor(self) -> None:
        """From the loop's own callback: drop the backlog; the next tick is due one period after
        this one ends (ticks given up are not counted in :attr:`skipped`: the caller accounts
        for them)."""
        self._reanchor = True

    def stop(self, timeout: float | None = 2.0) -> None:
        """Ask the loop to end after the current tick and wait for it (s)."""
        self.request_stop()
        self.join(timeout)

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick; returns at once (a node stopping
        several loops asks them all first, then joins each: the waits overlap)."""
        self._stop.set()
        self._wake.set()

    def join(self, timeout: float | None = 2.0) -> bool:
        """Wait up to ``timeout`` s for the thread to end; True if it has (or never started)."""
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._stop.is_set()

    def _wait_until(self, deadline: float) -> None:
        now = time.perf_counter()
        coarse = deadline - now - self.spin_window_s
        if coarse > 0.002:                      # long waits: interruptible by stop() and set_rate()
            if self._wake.wait(coarse - 0.001):
                return
            now = time.perf_counter()
            coarse = deadline - now - self.spin_window_s
        if coarse > 0:
            time.sleep(coarse)
        while time.perf_counter() < deadline and not self._stop.is_set():
            os.sched_yield()

    def _set_realtime(self) -> None:
        if self.realtime_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.realtime_priority))
            self.realtime = f"SCHED_FIFO {self.realtime_priority}"
        except (OSError, AttributeError) as e:
            self.realtime = f"refused ({e})"

    def _run(self) -> None:
        set_thread_name(self._thread.name)
        set_thread_timer_slack(1000)
        self._set_realtime()
        period = self.period
        start = time.perf_counter() + period
        k = 0                                   # index of the next tick to run
        n_sched = 0                             # schedule index of that tick
        prev = None
        while not self._stop.is_set():
            if self._new_period is not None:    # set_rate(): re-anchor after the last deadline
                self._wake.clear()
                last = start + (n_sched - 1) * period
                period, self._new_period = self._new_period, None
                self.period = period
                self.max_lag_s = max(self._max_lag_arg, 2 * period)
                start, n_sched = last + period, 0
            deadline = start + n_sched * period
            self._wait_until(deadline)
            if self._stop.is_set():
                break
            if self._new_period is not None or time.perf_counter() < deadline:
                continue                        # woken early by set_rate()
            t = time.perf_counter()
            late = t - deadline
            if late > self.max_lag_s:           # stall: give up the missed ticks, re-anchor
                missed = int(late / period)
                self.skipped += missed
                start = t - n_sched * period - missed * period
                n_sched += missed
                deadline = start + n_sched * period
                late = t - deadline
            if prev is not None:
                self.periods.append(t - prev)
            prev = t
            self.lateness.append(late)
            try:
                self.callback(k)
            except BaseException as e:          # noqa: BLE001 - reported, loop ends
                self.error = e
                if self.on_error is not None:
                    self.on_error(e)
                break
            t_end = time.perf_counter()
            self.work.append(t_end - t)
            k += 1
            n_sched += 1
            self.ticks = k
            if self._reanchor:
                self._reanchor = False
                start = t_end + period - n_sched * period
