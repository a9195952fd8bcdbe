"""`ros2 bag info`-style text for a bag (same labels, 19-column indentation, local time)."""
import time

from .reader import BagReader

_INDENT = 19


def format_size(n: int) -> str:
    """Bytes as `ros2 bag info` prints them: B, KiB, MiB, GiB, TiB (one decimal above B)."""
    size, units, i = float(n), ["B", "KiB", "MiB", "GiB", "TiB"], 0
    while size >= 1024 and i < 4:
        size /= 1024
        i += 1
    return f"{size:.0f} {units[i]}" if i == 0 else f"{size:.1f} {units[i]}"


def _sec(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def format_time_point(ns: int) -> str:
    """'Mon dd yyyy HH:MM:SS.nnnnnnnnn (sec.nsec)' in local time, as ros2 bag info."""
    t = time.localtime(ns // 1_000_000_000)
    day = f"{t.tm_mday:2d}"
    return (f"{time.strftime('%b', t)} {day} {t.tm_year} {time.strftime('%H:%M:%S', t)}."
            f"{ns % 1_000_000_000:09d} ({_sec(ns)})")


def describe_bad_chunk(c: dict) -> str:
    """One line naming a damaged chunk (BagReader.verify)."""
    span = ""
    if c.get("start_ns") is not None:
        span = f", log time {_sec(c['start_ns'])}..{_sec(c['end_ns'])} s"
    return (f"{c['file']}: chunk at byte {c['offset']} ({c['length']} bytes{span}, "
            f"{c['messages']} messages by its index): {c['reason']}")


def format_info(reader: BagReader, bad_chunks=None) -> str:
    """The info text of an open bag: counts, times and topics of what its files hold
    (`BagReader.content`, not metadata.yaml's counts), and, when the bag is truncated,
    repaired or disagrees with its metadata.yaml, a last `Incomplete:` block saying why; with
    ``bad_chunks`` (BagReader.verify) a `Corrupt:` block naming every damaged chunk."""
    md = reader.content()
    lines = [""]
    paths = md.relative_file_paths or [f.name for f in reader.files]
    lines.append("Files:             " + (paths[0] if paths else ""))
    lines += [" " * _INDENT + p for p in paths[1:]]
    lines.append("Bag size:          " + format_size(md.bag_size))
    lines.append("Storage id:        " + md.storage_identifier)
    lines.append("ROS Distro:        " + (md.ros_distro or "unknown"))
    lines.append("Duration:          " + _sec(md.duration_ns) + "s")
    lines.append("Start:             " + format_time_point(md.starting_time_ns))
    lines.append("End:               " + format_time_point(md.starting_time_ns + md.duration_ns))
    lines.append("Messages:          " + str(md.message_count))
    topics = sorted(md.topics, key=lambda t: t.name)
    rows = [f"Topic: {t.name} | Type: {t.type} | Count: {t.message_count} | "
            f"Serialization Format: {t.serialization_format}" for t in topics]
    lines.append("Topic information: " + (rows[0] if rows else ""))
    lines += [" " * _INDENT + r for r in rows[1:]]
    lines.append("Service:           0")
    lines.append("Service information: ")
    reasons = reader.incomplete()
    if reasons:
        lines.append("Incomplete:        " + reasons[0])
        lines += [" " * _INDENT + r for r in reasons[1:]]
    if bad_chunks:
        n = sum(c["messages"] for c in bad_chunks)
        rows = [f"{len(bad_chunks)} chunk(s) fail their check; their {n} messages cannot be trusted "
                "(`deform-sim bag repair` keeps every other chunk)"] + [describe_bad_chunk(c) for c in bad_chunks]
        lines.append("Corrupt:           " + rows[0])
        lines += [" " * _INDENT + r for r in rows[1:]]
    return "\n".join(lines) + "\n"
