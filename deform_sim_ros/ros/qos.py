"""QoS profiles of the session's topics.

Publishers offer RELIABLE so that every subscriber matches (a reliable writer serves both
reliable and best-effort readers; the recorder subscribes with what the writers offer).
Subscribers on the 1 kHz haptic topics ask BEST_EFFORT with a history of one: the newest sample
is the one that matters (a queue of older ones is latency: 5 queued poses at 1 kHz are 5 ms), and
a lost sample is replaced 1 ms later rather than retransmitted.

- :data:`HAPTIC_PUB`  /operator/pose, /probe/pose, /probe/wrench, /operator/force_feedback, the
  driver command topics: reliable, keep_last 5000, volatile. A reliable reader that falls behind
  (a recorder on a loaded machine, starved for up to 1.5 s here) is repaired from the writer's
  history only after the writer's next heartbeat (Fast DDS: every 3 s) and its NACK: the history
  must outlive that, 5 s at 1 kHz (1000 lost up to 389 steps of wrench in a row, docs/bags.md);
  best-effort haptic readers are not slowed by it.
- :data:`HAPTIC_SUB`  subscriptions to those: best_effort, keep_last 1.
- :data:`MESH`        /deformable/mesh: reliable, keep_last 1 (a late frame is superseded).
- :data:`APPLIED`     /deformable/probe_applied: reliable, keep_last 1000, transient_local, so a
  recorder that joins a little late still receives the applied poses it needs to re-simulate.
- :data:`SCENE`       deformable/scene: reliable, keep_last 1, transient_local (a recorder started at
  any time gets the scene; bag/session.py).
- :data:`KEYFRAME`    deformable/keyframe: reliable, keep_last 10 (10 s: outlives a repair after the 3 s heartbeat; 4 lost 15 of 525 in a 10-minute soak), volatile (a late recorder's first
  keyframe is one published after it matched, so that what follows it is in the bag).
- :data:`DIAGNOSTICS` /diagnostics: reliable, keep_last 10.
- :data:`CLOCK`       /clock: reliable, keep_last 1 (rclpy's time source reads it best-effort).
"""
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

HAPTIC_PUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
HAPTIC_SUB = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
MESH = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
APPLIED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
SCENE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
KEYFRAME = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                   reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
