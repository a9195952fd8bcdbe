"""BagWriter: a rosbag2 (Jazzy, MCAP storage) bag directory, written as rosbag2 writes it.

The directory holds `<dirname>_0.mcap` and, once closed, `metadata.yaml`. The MCAP file has
profile `ros2`, one schema per type (encoding `ros2msg`, full definition, see `msgdefs`), one
channel per topic (message encoding `cdr`, channel metadata `offered_qos_profiles` and
`topic_type_hash`), messages in zstd (or lz4) compressed chunks with message indexes, and at
close a metadata record `rosbag2` holding `serialized_metadata`, then the summary and footer.

Log-time order: messages are written in non-decreasing log time within the file, and chunks
do not overlap in time, whatever order `write` is called in, within a reorder window W
(`reorder_window_s`, default 0.5 s). `write` puts a message in the window (a heap on log time);
a message leaves it, into the open chunk, once the newest log time given to `write` is W past
it, or when no message has come for W of wall time (`flush_if_due`), or when the window holds
more than `reorder_max_bytes`. The open chunk is kept as a sorted list and written (as one MCAP
chunk) when it holds `chunk_size` bytes or spans `chunk_interval_s`. A message that comes later
than W is still written: at its place in the open chunk if it is not older than the last
chunk already in the file (`late_messages` counts these; order is kept), else at the head of
the open chunk, out of order (`out_of_order_messages` counts these). Memory: the window holds
at most W times the input rate (and never more than `reorder_max_bytes`), plus the open chunk
(`chunk_size` bytes). Latency: a message reaches the file W plus at most one chunk interval
after it was written.

Crash safety: a chunk is written to the file (os.write, so it survives the process being
killed) as soon as it holds `chunk_size` bytes or spans `chunk_interval_s` of log time, or when
`flush_if_due` finds it older than that in wall time. After SIGKILL everything up to the last
complete chunk is readable (BagReader) and `repair` rebuilds the file and metadata.yaml; what
was in the window and the open chunk (W plus at most one chunk interval) is lost.
Message bytes are written as given: no deserialisation.
"""
import bisect
import heapq
import os
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, IndexType, Writer as McapWriter

from . import msgdefs, qos as qos_mod
from .errors import BagError, BagExistsError
from .metadata import METADATA_FILENAME, BagMetadata, FileInfo, TopicInfo

DEFAULT_CHUNK_SIZE = 1024 * 1024  # bytes of uncompressed records per chunk
DEFAULT_CHUNK_INTERVAL_S = 0.5    # s of log time (or wall time) a chunk may span
DEFAULT_REORDER_WINDOW_S = 0.5    # s of log time a message waits for earlier ones
DEFAULT_REORDER_MAX_BYTES = 64 * 1024 * 1024  # the window never holds more than this
_RECORD_OVERHEAD = 31             # bytes of an MCAP message record besides its data
CUSTOM_DATA_RECORD = "deform_sim_ros.custom_data"
LIBRARY = "deform_sim_ros.bag (rosbag2_storage_mcap compatible)"
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class _FdSink:
    """Unbuffered file sink for mcap.Writer: every write reaches the OS at once."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def is_bag_dir(path: Path) -> bool:
    """True when `path` holds a metadata.yaml or an .mcap file."""
    return path.is_dir() and ((path / METADATA_FILENAME).exists() or any(path.glob("*.mcap")))


def prepare_output_dir(path, overwrite: bool = False) -> Path:
    """Create the bag directory. An existing bag there is an error unless `overwrite`, which
    deletes only its metadata.yaml and *.mcap files (nothing outside the directory)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise BagExistsError(f"{path}: exists and is not a directory")
    if is_bag_dir(path):
        if not overwrite:
            raise BagExistsError(f"{path}: already holds a bag (pass overwrite to replace it)")
        for f in [path / METADATA_FILENAME, *path.glob("*.mcap")]:
            if f.is_file():
                f.unlink()
    path.mkdir(parents=True, exist_ok=True)
    return path


class BagWriter:
    """Write one bag directory.

    :param path: bag directory (created; must not hold a bag unless `overwrite`).
    :param compression: 'zstd' (default), 'lz4' or 'none' (chunk compression).
    :param chunk_size: bytes of records after which a chunk is written.
    :param chunk_interval_s: s of log time after which a chunk is written.
    :param custom_data: str->str written to metadata.yaml `custom_data`.
    :param reorder_window_s: s of log time a message is held for earlier ones (module doc);
        0 writes in call order.
    :param reorder_max_bytes: bytes the reorder window may hold; beyond, the oldest leave early.
    """

    def __init__(self, path, overwrite=False, compression="zstd", chunk_size=DEFAULT_CHUNK_SIZE,
                 chunk_interval_s=DEFAULT_CHUNK_INTERVAL_S, custom_data=None, ros_distro="jazzy",
                 reorder_window_s=DEFAULT_REORDER_WINDOW_S,
                 reorder_max_bytes=DEFAULT_REORDER_MAX_BYTES):
        if compression not in _COMPRESSION:
            raise ValueError(f"compression={compression!r}: allowed {sorted(_COMPRESSION)}")
        if int(chunk_size) <= 0:
            raise ValueError(f"chunk_size={chunk_size!r}: must be > 0 bytes")
        if float(chunk_interval_s) <= 0:
            raise ValueError(f"chunk_interval_s={chunk_interval_s!r}: must be > 0 s")
        if not 0 <= float(reorder_window_s) <= 10:
            raise ValueError(f"reorder_window_s={reorder_window_s!r}: allowed 0 <= s <= 10")
        if int(reorder_max_bytes) < 0:
            raise ValueError(f"reorder_max_bytes={reorder_max_bytes!r}: must be >= 0 bytes")
        self.path = prepare_output_dir(path, overwrite)
        self.file_name = f"{self.path.name}_0.mcap"
        self._sink = _FdSink(self.path / self.file_name)
        self._mcap = McapWriter(self._sink, chunk_size=2**62, compression=_COMPRESSION[compression],
                                index_types=IndexType.ALL, repeat_channels=True, repeat_schemas=True,
                                use_chunking=True, use_statistics=True, use_summary_offsets=True,
                                enable_crcs=True)
        self._mcap.start(profile="ros2", library=LIBRARY)
        if custom_data:
            # Non-rosbag2 record (rosbag2 ignores other names): keeps custom_data recoverable
            # by `repair` when the writer is killed before the `rosbag2` record is written.
            self._mcap.add_metadata(CUSTOM_DATA_RECORD, {str(k): str(v) for k, v in custom_data.items()})
        self._chunk_size = int(chunk_size)
        self._chunk_interval_ns = int(float(chunk_interval_s) * 1e9)
        self._custom_data = dict(custom_data or {})
        self._ros_distro = ros_distro
        self._schemas = {}   # type -> schema id
        self._channels = {}  # topic -> channel id
        self._topics = {}    # topic -> TopicInfo
        self._lock = threading.Lock()
        self._window_ns = int(round(float(reorder_window_s) * 1e9))
        self._window_max_bytes = int(reorder_max_bytes)
        self._window = []          # heap of (log_ns, arrival no., channel, publish_ns, seq, data)
        self._window_bytes = 0
        self._arrivals = 0
        self._newest_ns = None     # newest log time given to write()
        self._newest_wall = None   # monotonic time of the last write()
        self._released_ns = None   # newest log time released from the window
        self._chunk = []           # the open chunk, sorted on log time: same tuples
        self._chunk_keys = []      # its log times (bisect)
        self._written_end_ns = None  # last log time of the chunks already in the file
        self._pending_bytes = 0
        self._pending_first_ns = None
        self._pending_wall = None
        self.late_messages = 0           # came later than the window, written in order
        self.out_of_order_messages = 0   # came after their place was in the file
        self.max_lateness_ns = 0         # how far behind the newest log time a message came
        self._first_ns = None
        self._last_ns = None
        self._count = 0
        self.chunks_written = 0
        self.closed = False

    # ---- topics --------------------------------------------------------------------------
    def add_topic(self, name, type_name, offered_qos_profiles=None, type_description_hash=None,
                  message_definition=None, serialization_format="cdr") -> TopicInfo:
        """Register a topic (once; a second call with the same type is a no-op).

        :param offered_qos_profiles: list of v9 QoS dicts (see `qos`), or rclpy profiles.
        :param type_description_hash: 'RIHS01_...'; default read from the type's .json.
        :param message_definition: ros2msg text; default built from the shipped .msg files.
        """
        type_name = msgdefs.normalize_type(type_name)
        with self._lock:
            self._check_open()
            if name in self._topics:
                known = self._topics[name]
                if known.type != type_name:
                    raise BagError(f"topic {name}: already recorded as {known.type}, not {type_name}")
                return known
            profiles = [p if isinstance(p, dict) else qos_mod.from_rclpy(p)
                        for p in (offered_qos_profiles or [])]
            qos_yaml = qos_mod.dumps(profiles)
            if type_description_hash is None:
                type_description_hash = msgdefs.type_description_hash(type_name)
            if type_name not in self._schemas:
                text = message_definition if message_definition is not None \
                    else msgdefs.message_definition(type_name)
                self._schemas[type_name] = self._mcap.register_schema(
                    name=type_name, encoding="ros2msg", data=text.encode("utf-8"))
            self._channels[name] = self._mcap.register_channel(
                topic=name, message_encoding=serialization_format,
                schema_id=self._schemas[type_name],
                metadata={"offered_qos_profiles": qos_yaml,
                          "topic_type_hash": type_description_hash})
            info = TopicInfo(name=name, type=type_name, serialization_format=serialization_format,
                             offered_qos_profiles=profiles,
                             type_description_hash=type_description_hash)
            self._topics[name] = info
            return info

    @property
    def topics(self) -> dict:
        return dict(self._topics)

    def message_counts(self) -> dict:
        """topic -> messages written so far."""
        return {n: t.message_count for n, t in self._topics.items()}

    # ---- messages ------------------------------------------------------------------------
    def write(self, topic, data, log_time_ns, publish_time_ns=None, sequence=0) -> None:
        """Queue one serialized (CDR) message; times in ns (log time = receive time). It is
        written in log-time order (module doc)."""
        log_time_ns = int(log_time_ns)
        with self._lock:
            self._check_open()
            channel = self._channels.get(topic)
            if channel is None:
                raise BagError(f"topic {topic}: not added (call add_topic first)")
            self._topics[topic].message_count += 1
            self._count += 1
            if self._first_ns is None or log_time_ns < self._first_ns:
                self._first_ns = log_time_ns
            if self._last_ns is None or log_time_ns > self._last_ns:
                self._last_ns = log_time_ns
            if self._newest_ns is not None:
                self.max_lateness_ns = max(self.max_lateness_ns, self._newest_ns - log_time_ns)
            item = (log_time_ns, self._arrivals, channel,
                    log_time_ns if publish_time_ns is None else int(publish_time_ns), sequence, data)
            self._arrivals += 1
            self._newest_wall = time.monotonic()
            if self._released_ns is not None and log_time_ns < self._released_ns:
                self._place_late(item)  # behind what has left the window already
            else:
                heapq.heappush(self._window, item)
                self._window_bytes += len(data) + _RECORD_OVERHEAD
            if self._newest_ns is None or log_time_ns > self._newest_ns:
                self._newest_ns = log_time_ns
            self._release(self._newest_ns - self._window_ns)

    def _place_late(self, item) -> None:
        """A message older than one already released: at its place in the open chunk if the
        file holds nothing later, else at the chunk's head (out of order, counted)."""
        log_ns = item[0]
        if self._written_end_ns is None or log_ns >= self._written_end_ns:
            self.late_messages += 1
            i = bisect.bisect_right(self._chunk_keys, log_ns)
        else:
            self.out_of_order_messages += 1
            i = 0
        self._chunk.insert(i, item)
        self._chunk_keys.insert(i, log_ns)
        self._add_to_chunk_stats(item)

    def _add_to_chunk_stats(self, item) -> None:
        if self._pending_first_ns is None:
            self._pending_first_ns = item[0]
            self._pending_wall = time.monotonic()
        self._pending_first_ns = min(self._pending_first_ns, item[0])
        self._pending_bytes += len(item[5]) + _RECORD_OVERHEAD

    def _release(self, horizon_ns) -> None:
        """Move every message with log time <= horizon_ns (and the oldest beyond the byte
        bound) from the window to the open chunk, writing chunks as they fill."""
        window = self._window
        while window and (window[0][0] <= horizon_ns or self._window_bytes > self._window_max_bytes):
            item = heapq.heappop(window)
            self._window_bytes -= len(item[5]) + _RECORD_OVERHEAD
            self._released_ns = item[0]
            self._chunk.append(item)
            self._chunk_keys.append(item[0])
            self._add_to_chunk_stats(item)
            if (self._pending_bytes >= self._chunk_size
                    or item[0] - self._pending_first_ns >= self._chunk_interval_ns):
                self._write_chunk()

    def _write_chunk(self) -> None:
        if not self._chunk:
            return
        add = self._mcap.add_message
        for log_ns, _n, channel, pub_ns, seq, data in self._chunk:
            add(channel_id=channel, log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq)
        last = self._chunk_keys[-1]
        self._written_end_ns = last if self._written_end_ns is None else max(self._written_end_ns, last)
        self._chunk, self._chunk_keys = [], []
        self._mcap.flush()
        self.chunks_written += 1
        self._pending_bytes = 0
        self._pending_first_ns = None
        self._pending_wall = None

    def flush(self) -> None:
        """Empty the reorder window and write the chunk in progress now (smaller chunks
        compress less well; a message older than what is flushed comes out of order)."""
        with self._lock:
            self._check_open()
            self._release_all()
            self._write_chunk()

    def _release_all(self) -> None:
        if self._window:
            self._release(max(item[0] for item in self._window))

    def flush_if_due(self) -> bool:
        """Empty the reorder window when no message has come for W of wall time, and write
        the chunk in progress if it is older than chunk_interval_s in wall time; call
        periodically so that a quiet recording does not keep messages in memory."""
        with self._lock:
            if self.closed:
                return False
            now = time.monotonic()
            if self._window and (now - self._newest_wall) * 1e9 >= self._window_ns:
                self._release_all()
            if self._pending_wall is None or (now - self._pending_wall) * 1e9 < self._chunk_interval_ns:
                return False
            self._write_chunk()
            return True

    @property
    def buffered(self) -> int:
        """Messages given to write() that are not in the file yet (window + open chunk)."""
        return len(self._window) + len(self._chunk)

    # ---- closing -------------------------------------------------------------------------
    def metadata(self) -> BagMetadata:
        """What metadata.yaml will say, from what has been written so far."""
        start = self._first_ns or 0
        dur = (self._last_ns - self._first_ns) if self._first_ns is not None else 0
        return BagMetadata(
            topics=[TopicInfo(**vars(t)) for t in self._topics.values()],
            files=[FileInfo(self.file_name, start, dur, self._count)],
            starting_time_ns=start, duration_ns=dur, message_count=self._count,
            custom_data=dict(self._custom_data), ros_distro=self._ros_distro)

    def set_custom_data(self, key: str, value: str) -> None:
        """Add or replace a metadata.yaml ``custom_data`` entry (written at close)."""
        self._custom_data[str(key)] = str(value)

    def close(self) -> BagMetadata:
        """Write the last chunk, the `rosbag2` metadata record, summary, footer; then
        metadata.yaml. Idempotent."""
        with self._lock:
            if self.closed:
                return self.metadata()
            self._release_all()
            self._write_chunk()
            md = self.metadata()
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": md.serialized()})
            self._mcap.finish()
            self._sink.fsync()
            self._sink.close()
            self.closed = True
            md.bag_size = (self.path / self.file_name).stat().st_size
            md.write(self.path)
            return md

    def _check_open(self):
        if self.closed:
            raise BagError(f"{self.path}: writer already closed")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
