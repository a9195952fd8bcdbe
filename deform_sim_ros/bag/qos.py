"""QoS profiles as rosbag2 (metadata version 9) stores them.

A profile is a plain dict with the keys, in order, that rosbag2_storage writes:
history, depth, reliability, durability, deadline{sec,nsec}, lifespan{sec,nsec}, liveliness,
liveliness_lease_duration{sec,nsec}, avoid_ros_namespace_conventions. Policies are the rmw
strings (`keep_last`, `reliable`, `volatile`, `automatic`, `unknown`, ...); durations are
seconds and nanoseconds, RMW_DURATION_INFINITE being {sec: 9223372036, nsec: 854775807}.

No rclpy import: `from_rclpy` duck-types an rclpy QoSProfile (what
`get_publishers_info_by_topic` returns) and `to_rclpy` is handed the rclpy.qos module.
"""
from . import _yaml

INFINITE_NS = 9223372036854775807
_POLICIES = {
    "history": {"system_default", "keep_last", "keep_all", "unknown"},
    "reliability": {"system_default", "reliable", "best_effort", "best_available", "unknown"},
    "durability": {"system_default", "transient_local", "volatile", "best_available", "unknown"},
    "liveliness": {"system_default", "automatic", "manual_by_node", "manual_by_topic",
                   "best_available", "unknown"},
}
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def duration(ns: int) -> dict:
    """{sec, nsec} of a duration in nanoseconds (as rmw_time_t)."""
    ns = int(ns)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def duration_ns(d: dict) -> int:
    """Nanoseconds of a {sec, nsec} duration."""
    return int(d["sec"]) * 1_000_000_000 + int(d["nsec"])


def profile(history="keep_last", depth=10, reliability="reliable", durability="volatile",
            deadline_ns=INFINITE_NS, lifespan_ns=INFINITE_NS, liveliness="automatic",
            liveliness_lease_duration_ns=INFINITE_NS, avoid_ros_namespace_conventions=False) -> dict:
    """A profile dict; policy names are checked against the rmw names."""
    p = {
        "history": history, "depth": int(depth), "reliability": reliability,
        "durability": durability, "deadline": duration(deadline_ns),
        "lifespan": duration(lifespan_ns), "liveliness": liveliness,
        "liveliness_lease_duration": duration(liveliness_lease_duration_ns),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }
    validate(p)
    return p


def validate(p: dict) -> dict:
    """Raise ValueError naming the key and the allowed values if `p` is not a v9 profile."""
    for key, allowed in _POLICIES.items():
        if p.get(key) not in allowed:
            raise ValueError(f"QoS {key}={p.get(key)!r}: allowed {sorted(allowed)}")
    for key in _DURATIONS:
        d = p.get(key)
        if not isinstance(d, dict) or "sec" not in d or "nsec" not in d:
            raise ValueError(f"QoS {key}={d!r}: expected a mapping with sec and nsec")
    if not isinstance(p.get("depth"), int) or p["depth"] < 0:
        raise ValueError(f"QoS depth={p.get('depth')!r}: expected an integer >= 0")
    return p


# rmw enum values (rmw/types.h) -> rmw policy names; index = enum value.
_ENUMS = {
    "history": ["system_default", "keep_last", "keep_all", "unknown"],
    "reliability": ["system_default", "reliable", "best_effort", "unknown", "best_available"],
    "durability": ["system_default", "transient_local", "volatile", "unknown", "best_available"],
    "liveliness": ["system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
                   "best_available"],
}


def _policy_name(kind: str, value) -> str:
    """rmw name of a policy given as an rclpy enum, an int or a name."""
    if isinstance(value, str):
        return value.lower()
    try:
        index = int(value)  # IntEnum members and plain ints alike
    except (TypeError, ValueError):
        return "unknown"
    table = _ENUMS[kind]
    return table[index] if 0 <= index < len(table) else "unknown"


def _ns(value) -> int:
    if value is None:
        return INFINITE_NS
    ns = getattr(value, "nanoseconds", value)
    ns = int(ns)
    return INFINITE_NS if ns < 0 or ns >= INFINITE_NS else ns


def from_rclpy(qos) -> dict:
    """The v9 dict of an rclpy QoSProfile (duck-typed: .history, .depth, .reliability, ...)."""
    return profile(
        history=_policy_name("history", qos.history), depth=int(qos.depth),
        reliability=_policy_name("reliability", qos.reliability),
        durability=_policy_name("durability", qos.durability),
        deadline_ns=_ns(qos.deadline), lifespan_ns=_ns(qos.lifespan),
        liveliness=_policy_name("liveliness", qos.liveliness),
        liveliness_lease_duration_ns=_ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
    )


def from_legacy(p: dict) -> dict:
    """A profile from metadata version <= 8, whose policies are rmw enum integers."""
    out = dict(p)
    for kind in _ENUMS:
        out[kind] = _policy_name(kind, p.get(kind, "unknown"))
    for key in _DURATIONS:
        out.setdefault(key, duration(INFINITE_NS))
    out.setdefault("avoid_ros_namespace_conventions", False)
    out.setdefault("depth", 0)
    return out


def dumps(profiles: list) -> str:
    """The YAML string rosbag2 puts in an MCAP channel's `offered_qos_profiles` metadata."""
    return _yaml.dump([validate(dict(p)) for p in profiles])


def loads(text: str) -> list:
    """Parse an `offered_qos_profiles` string (v9 names or legacy integers) into dicts."""
    import yaml

    if not text or not text.strip():
        return []
    data = yaml.safe_load(text)
    if data is None:
        return []
    if not isinstance(data, list):
        raise ValueError(f"offered_qos_profiles: expected a YAML sequence, got {type(data).__name__}")
    return [from_legacy(p) for p in data]


def to_rclpy(p: dict, rclpy_qos, depth=None):
    """An rclpy QoSProfile offering what `p` records (history kept local, as rosbag2 play
    does: keep_last(depth or p's depth or 10))."""
    def enum(cls, name, default):
        try:
            return cls[name.upper()]
        except KeyError:
            return default

    reliability = enum(rclpy_qos.ReliabilityPolicy, p.get("reliability", "reliable"),
                       rclpy_qos.ReliabilityPolicy.RELIABLE)
    if reliability == rclpy_qos.ReliabilityPolicy.UNKNOWN:
        reliability = rclpy_qos.ReliabilityPolicy.RELIABLE
    durability = enum(rclpy_qos.DurabilityPolicy, p.get("durability", "volatile"),
                      rclpy_qos.DurabilityPolicy.VOLATILE)
    if durability == rclpy_qos.DurabilityPolicy.UNKNOWN:
        durability = rclpy_qos.DurabilityPolicy.VOLATILE
    keep = int(depth or p.get("depth") or 10)
    return rclpy_qos.QoSProfile(history=rclpy_qos.HistoryPolicy.KEEP_LAST, depth=keep,
                                reliability=reliability, durability=durability)
