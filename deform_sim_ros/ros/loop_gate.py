"""Nothing moves before the loop is closed: the start gate of the operator-side executables.

An operator (virtual_device, operator_demo) that streams poses before its publisher is matched
loses them, and one that moves before the simulation answers pushes open loop: the issue-16
runs went 1 cm into the body with zero force for 0.4–1.1 s, then felt the saturated force at
once. :class:`LoopGate` holds the motion until

1. its ``operator/pose`` publisher is matched (a subscription: probe_node, or a channel),
2. its ``operator/force_feedback`` subscription is matched (a publisher), and
3. a first feedback message has arrived — probe_node publishes none before the simulation's
   first wrench or local model (probe_node's docstring), so this one says the whole loop,
   operator → probe_node → sim_node → probe_node → operator, is there;

it logs one line when it starts waiting (what it waits for), one when the loop is closed, and,
if ``timeout_s`` passes first, a fatal line naming what was missing, and stops the node with
:data:`EXIT_LOOP_NOT_CLOSED`. ``timeout_s`` 0 does not wait (a script run with no simulation).
"""
from __future__ import annotations

import time
from typing import Callable

from . import params as P

EXIT_LOOP_NOT_CLOSED = 3
POLL_S = 0.02

#: The parameter row both operators declare. 180 s: sim_node compiles its kernels before it
#: answers, up to 114 s seen on a cold, busy machine.
START_TIMEOUT = P.Param("start_timeout_s", 180.0, "wait this long at start for the loop to close (operator/pose "
                        "and operator/force_feedback matched, a first feedback received) before moving, then "
                        "fail (exit code 3); 0: do not wait (a script with no simulation)", "s",
                        low=0.0, high=3600.0, read_only="the start is over once the loop is closed")


class LoopGate:
    """Polls the three conditions on a ROS timer of ``node``; calls ``on_closed()`` once."""

    def __init__(self, node, pose_pub, feedback_topic: str, timeout_s: float, on_closed: Callable[[], None],
                 first_feedback: Callable[[], bool]):
        self.node, self.pub, self.topic = node, pose_pub, feedback_topic
        try:                                # the absolute name in messages, as the publisher's
            self.topic_name = node.resolve_topic_name(feedback_topic)
        except Exception:  # noqa: BLE001 - an rclpy without it: the relative name
            self.topic_name = feedback_topic
        self.timeout_s = float(timeout_s)
        self.on_closed = on_closed
        self.first_feedback = first_feedback
        self.closed = False
        self.waited_s = 0.0
        self._t0 = None
        self._timer = None

    def missing(self) -> list[str]:
        """What the loop still lacks (empty: closed)."""
        out = []
        pose_topic = self.pub.topic_name
        if self.pub.get_subscription_count() == 0:
            out.append(f"a subscriber of {pose_topic}")
        if self.node.count_publishers(self.topic) == 0:
            out.append(f"a publisher of {self.topic_name}")
        if not self.first_feedback():
            out.append(f"a first message on {self.topic_name} (probe_node sends it once sim_node's wrench arrives)")
        return out

    def start(self) -> None:
        self._t0 = time.monotonic()
        if self.timeout_s <= 0:
            self._close()
            return
        miss = self.missing()
        if not miss:
            self._close()
            return
        self.node.get_logger().info(
            f"waiting for the loop to close before moving (up to start_timeout_s = {self.timeout_s:g} s): "
            + "; ".join(miss))
        self._timer = self.node.create_timer(POLL_S, self._poll)

    def _poll(self) -> None:
        if self.closed:
            return
        miss = self.missing()
        if not miss:
            self._close()
            return
        if time.monotonic() - self._t0 > self.timeout_s:
            self._cancel()
            self.node.exit_code = EXIT_LOOP_NOT_CLOSED
            msg = (f"the loop did not close within start_timeout_s = {self.timeout_s:g} s, nothing moved; "
                   f"missing: {'; '.join(miss)} (is sim_node running, in this namespace and ROS_DOMAIN_ID?)")
            self.node.get_logger().fatal(msg)
            import rclpy

            rclpy.try_shutdown()

    def _cancel(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self.node.destroy_timer(self._timer)
            self._timer = None

    def _close(self) -> None:
        self._cancel()
        self.closed = True
        self.waited_s = time.monotonic() - self._t0
        self.on_closed()
