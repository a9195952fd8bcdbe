"""Executor choice and the common ``main()`` of the executables.

Executor: ``rclpy.experimental.EventsExecutor`` where available (measured here: 0.27 ms p50 and
0.8–1.3 ms p99 one-way at 1 kHz, half the CPU of the SingleThreadedExecutor), else
``SingleThreadedExecutor``. With rclpy 7.1.x the EventsExecutor's argument-less ``spin()``
never runs timers and deadlocks a publisher in another thread of the process, while
``spin_until_future_complete`` with a timeout works; :func:`spin` therefore loops on that. Timers
of the EventsExecutor also lose ticks, so the nodes run their periodic work in
:class:`deform_sim_ros.ros.rate.RateLoop` threads and use the executor only for subscriptions and
services.

Shutdown (:mod:`deform_sim_ros.ros.shutdown`): SIGINT and SIGTERM only set a flag, never raise;
:func:`spin` returns within one slice of seeing it (or when the context is shut down, e.g. by
operator_demo at the end of its script), :func:`run_node` calls the node's ``close()`` (stop
its threads), destroys it, shuts rclpy down and exits 0. A
:class:`~deform_sim_ros.ros.params.ParameterError` (or a scene error) raised while the node is
built is logged as one line naming the parameter and exits with code 2.
"""
from __future__ import annotations

import sys
from typing import Callable

from . import shutdown
from .params import EXIT_BAD_PARAMETER, ParameterError

EXECUTORS = ("events", "single")


def make_executor(kind: str = "events", context=None):
    """An executor of ``kind`` ('events' falls back to 'single' if rclpy has no EventsExecutor)."""
    import rclpy.executors

    if kind == "events":
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except ImportError:
            pass
    elif kind != "single":
        raise ParameterError("executor", kind, "one of " + ", ".join(repr(e) for e in EXECUTORS))
    return rclpy.executors.SingleThreadedExecutor(context=context)


def spin(executor, context=None) -> None:
    """Process callbacks until SIGINT/SIGTERM (:func:`shutdown.requested`) or until the context
    shuts down — works around the Jazzy EventsExecutor ``spin()`` hang by spinning in slices of
    :data:`shutdown.SPIN_SLICE_S` on a future that the stop completes (:func:`shutdown.on_request`:
    the executor then returns after the callback it is running, not at the end of a slice, which
    under load and a 1 kHz stream lasted up to 1.7 s)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.task import Future

    stop = Future()          # completed by the signal's watch thread: the executor stops after its current callback

    def _stop():
        if not stop.done():
            stop.set_result(True)

    shutdown.on_request(_stop)
    try:
        while rclpy.ok(context=context) and not shutdown.requested():
            executor.spin_until_future_complete(stop, timeout_sec=shutdown.SPIN_SLICE_S)
    except (ExternalShutdownException, KeyboardInterrupt):
        pass
    finally:
        shutdown.remove_on_request(_stop)


def run_node(factory: Callable[[], object], args=None, bad_input: tuple[type, ...] = ()) -> int:
    """Init rclpy, build the node with ``factory()``, spin it, shut down; the exit code.

    ``factory`` returns a node with optional ``executor_kind`` (str), ``close()`` and
    ``exit_code`` (set by a node that ends its own spin on an error, e.g. a loop that did not close). Errors of
    the types in ``bad_input`` (besides ParameterError) are configuration errors: one log line,
    exit code 2. Any other exception propagates (traceback, exit code 1).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException

    shutdown.init_rclpy(args=args)
    node = executor = None
    code = 0
    try:
        with shutdown.starting(_snake(getattr(factory, "__name__", "node"))):
            node = factory()
        if shutdown.requested():            # a signal while it was being built: straight out, said so
            print(f"[INFO] {node.get_name()}: {shutdown.describe()} while starting; stopped before ready",
                  file=sys.stderr, flush=True)
        else:
            executor = make_executor(getattr(node, "executor_kind", "events"))
            executor.add_node(node)
            if hasattr(node, "start"):
                node.start()
            spin(executor)
            code = getattr(node, "exit_code", 0) or code    # a node that stopped itself on an error
    except (ParameterError,) + tuple(bad_input) as e:
        _log_error(node, e)
        code = EXIT_BAD_PARAMETER
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        if rclpy.ok():
            raise
        # the context was shut down (SIGINT) while the node was being built: a clean exit
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            try:
                if executor is not None:
                    executor.remove_node(node)
                node.destroy_node()
            except Exception:  # noqa: BLE001 - best effort on the way out
                pass
        rclpy.try_shutdown()
    return code


def _snake(name: str) -> str:
    """'SimNode' → 'sim_node' (the executable's name, for a log line before the node exists)."""
    import re

    return re.sub(r"(?<!^)(?=[A-Z])", "_", name).lower()


def _log_error(node, e: BaseException) -> None:
    msg = f"{type(e).__name__}: {e}"
    if node is not None:
        node.get_logger().fatal(msg)
    print(f"[FATAL] {msg}", file=sys.stderr, flush=True)


def main_exit(factory: Callable[[], object], bad_input: tuple[type, ...] = ()) -> None:
    """``run_node(factory)`` with ``sys.argv``, then exit with its code (the console-script
    entry) through :func:`shutdown.exit_process`, which skips the interpreter's module teardown."""
    shutdown.exit_process(run_node(factory, args=sys.argv, bad_input=bad_input))
