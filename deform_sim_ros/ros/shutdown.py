"""SIGINT and SIGTERM as a request to stop, never as an exception.

rclpy's own handlers (``rclpy.init()`` installs them) shut the context down from the signal and
then chain to Python's, which raises ``KeyboardInterrupt`` in the main thread at whatever
bytecode it runs next: inside ``RateLoop.stop()``'s join on the way out, or inside a callback
that C++ (pybind11) called, where it ends the process with ``terminate called after throwing an
instance of 'pybind11::error_already_set'``. SIGTERM, the signal ``ros2 launch`` and service
managers send, killed a plain Python node with status −15.

Here rclpy is initialised with ``SignalHandlerOptions.NO`` and both signals get a Python handler
that only sets a flag (:func:`requested`). Python runs it in the main thread between bytecodes,
so nothing is raised anywhere; the main loop sees the flag within one spin slice
(:data:`SPIN_SLICE_S`), stops the node's threads, destroys the node, shuts rclpy down and
returns exit code 0. A signal while the node is still being built is kept and honoured as soon
as it is built.
"""
from __future__ import annotations

import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
SPIN_SLICE_S = 0.05   # s: the longest the main loop runs without looking at the flag

_requested = threading.Event()
_received: list[int] = []
_starting: list[str] = []       # the node's name while it is being built (see starting())
_on_request: list = []          # called from the watch thread when a stop arrives (see on_request())


def _handler(signum, _frame) -> None:
    _received.append(signum)
    _requested.set()
    if _starting:
        _exit_while_starting()


def _exit_while_starting(signum: int | None = None) -> None:
    """A stop while the node is still being built (loading its scene, compiling its kernels: up
    to minutes on a cold cache) ends the process now, exit code 0: nothing of it is running yet
    and nothing needs to be stopped."""
    import os

    what = describe() if _received or signum is None else signal.Signals(signum).name
    msg = f"[INFO] {_starting[0]}: {what} while starting; stopped before ready\n"
    try:
        os.write(2, msg.encode())
    except OSError:
        pass
    os._exit(0)


def _watch(fd: int) -> None:
    """Wake-up fd reader: the C-level signal handler writes the signal's number to ``fd`` at once,
    even while the main thread is inside a long C call (LLVM compiling a kernel) where the Python
    handler cannot run until it returns; this thread then ends a process that is still starting."""
    import os

    while True:
        try:
            data = os.read(fd, 16)
        except OSError:
            return
        if not data:
            return
        stops = [b for b in data if b in (int(s) for s in SIGNALS)]
        if stops:
            _requested.set()
            if _starting:
                _exit_while_starting(stops[0])
            _notify()


def on_request(fn) -> None:
    """Call ``fn()`` (from the watch thread, at once) when SIGINT or SIGTERM arrives; now if one
    already has. :func:`.executor.spin` uses it to stop its executor within one callback: a slice of
    ``spin_until_future_complete`` with a 50 ms timeout lasted 0.8–1.7 s in probe_node beside two busy
    neighbours and a 1 kHz stream (its queue of events never emptied), so the flag alone, read
    between slices, came that late. Not from the Python handler: that runs between two bytecodes of
    the main thread, possibly inside the lock that ``fn`` takes."""
    _on_request.append(fn)
    if _requested.is_set():
        _notify()


def remove_on_request(fn) -> None:
    try:
        _on_request.remove(fn)
    except ValueError:
        pass


def _notify() -> None:
    for fn in list(_on_request):
        try:
            fn()
        except Exception:  # noqa: BLE001 - a stop must reach every listener
            pass


def install() -> None:
    """Make SIGINT and SIGTERM set the stop flag (main thread only: Python's rule), and have a
    thread watch a wake-up fd so that a stop while starting is honoured at once (:func:`starting`)."""
    import os

    for s in SIGNALS:
        signal.signal(s, _handler)
    if not getattr(install, "_watching", False):
        r, w = os.pipe()
        os.set_blocking(w, False)
        try:
            signal.set_wakeup_fd(w, warn_on_full_buffer=False)
        except ValueError:              # not the main thread: the Python handler alone
            os.close(r)
            os.close(w)
            return
        threading.Thread(target=_watch, args=(r,), name="signal_watch", daemon=True).start()
        install._watching = True


class starting:
    """``with starting(name):`` — while the node is being built, SIGINT/SIGTERM end the process at
    once with exit code 0 (a log line says so) instead of waiting for it to be ready."""

    def __init__(self, name: str):
        self.name = name

    def __enter__(self):
        _starting.append(self.name)
        if _requested.is_set():         # a signal that came before
            _exit_while_starting()
        return self

    def __exit__(self, *exc):
        _starting.clear()
        return False


def requested() -> bool:
    """Whether SIGINT or SIGTERM has been received since :func:`install`."""
    return _requested.is_set()


def received() -> list[int]:
    """The signals received, in order."""
    return list(_received)


def describe() -> str:
    """'SIGINT', 'SIGTERM', 'SIGINT, SIGTERM', ... : the signals received (for a log line)."""
    return ", ".join(signal.Signals(s).name for s in _received) or "no signal"


def wait(timeout: float | None = None) -> bool:
    """Block until a stop is requested (True) or ``timeout`` s pass (False).

    Only from a thread other than the main one: the handler itself runs in the main thread."""
    return _requested.wait(timeout)


def init_rclpy(args=None, context=None) -> None:
    """``rclpy.init`` without rclpy's signal handlers, with :func:`install`'s instead."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    install()
    rclpy.init(args=args, context=context, signal_handler_options=SignalHandlerOptions.NO)


def exit_process(code: int):
    """End the process with ``code``, once its nodes are destroyed and rclpy is shut down.

    The ``atexit`` handlers run and the streams are flushed, then ``os._exit``: the
    interpreter's own teardown of every module (numba's LLVM, scipy, the DDS bindings) is
    skipped. Measured on sim_node here: 0.45 s of CPU after the last atexit handler with the
    machine idle, so 1 s or more under load, for nothing the graph needs: destroying the nodes
    already removed their DDS participant.
    """
    import atexit
    import os
    import sys

    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - a closed pipe: nothing more to say
                pass
        os._exit(code)
