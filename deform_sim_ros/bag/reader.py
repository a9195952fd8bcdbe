"""BagReader: messages of a rosbag2 MCAP bag, including one whose writer was killed.

A bag is a directory with metadata.yaml and the .mcap files it lists, a directory with .mcap
files but no metadata.yaml (a recorder that did not close), or a single .mcap file. The MCAP
file is read record by record from the start (no summary needed): records are length-prefixed,
so a file cut anywhere yields every record before the cut, in particular every complete chunk.
A file that ends before its footer is *truncated* (`BagReader.truncated`); damage inside a
complete record (bad CRC, undecodable chunk, impossible opcode, in a closed file a length past
its end) is *corrupt* (BagCorruptError).
Messages come out in file order, which for our recorder is receive order; data is the
serialized CDR exactly as stored.
"""
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

from .errors import BagCorruptError, BagError, BagNotFoundError, BagTruncatedError, NotABagError
from .metadata import METADATA_FILENAME, BagMetadata, FileInfo, TopicInfo
from . import qos as qos_mod

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA, OP_DATA_END = 0x0C, 0x0F
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQI")


@dataclass
class BagMessage:
    """One stored message. Times in ns; data is the serialized (CDR) message."""
    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int = 0


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int
    metadata: dict


def _string(buf, pos):
    n = _U32.unpack_from(buf, pos)[0]
    pos += 4
    if pos + n > len(buf):
        raise ValueError("string runs past the end of its record")
    return bytes(buf[pos:pos + n]).decode("utf-8"), pos + n


def _map(buf, pos):
    total = _U32.unpack_from(buf, pos)[0]
    pos += 4
    end = pos + total
    out = {}
    while pos < end:
        k, pos = _string(buf, pos)
        v, pos = _string(buf, pos)
        out[k] = v
    return out, pos


def _parse_schema(body) -> Schema:
    sid = _U16.unpack_from(body, 0)[0]
    name, pos = _string(body, 2)
    enc, pos = _string(body, pos)
    n = _U32.unpack_from(body, pos)[0]
    return Schema(sid, name, enc, bytes(body[pos + 4:pos + 4 + n]))


def _parse_channel(body) -> Channel:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4)
    enc, pos = _string(body, pos)
    md, pos = _map(body, pos)
    return Channel(cid, topic, enc, sid, md)


def _decompress(compression, data, size, where):
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise BagCorruptError(f"{where}: unknown chunk compression {compression!r} (allowed: zstd, lz4, none)")


def has_footer(path) -> bool:
    """True when the MCAP file ends with a footer record and the magic (it was closed)."""
    path = Path(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise NotABagError(f"{path}: not an MCAP file (bad magic)")
        if size < 2 * len(MAGIC) + 29:
            return False
        f.seek(size - len(MAGIC) - 29)
        tail = f.read(29 + len(MAGIC))
    return tail[-len(MAGIC):] == MAGIC and tail[0] == OP_FOOTER and \
        _U64.unpack_from(tail, 1)[0] == 20


class McapScan:
    """Sequential record reader for one MCAP file that tolerates a missing tail.

    After iteration: `complete` (footer seen), `truncated_at` (byte offset where the last
    incomplete record starts, or None), `chunks` (complete chunks read), `metadata_records`.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.schemas = {}
        self.channels = {}
        self.metadata_records = {}
        self.header = None
        self.complete = False
        self.truncated_at = None
        self.chunks = 0
        self.size = self.path.stat().st_size
        with open(self.path, "rb") as f:
            head = f.read(len(MAGIC))
        if head != MAGIC:
            raise NotABagError(f"{self.path}: not an MCAP file (bad magic {head[:8]!r})")
        self.closed = has_footer(self.path)

    def _where(self, offset):
        return f"{self.path} at byte {offset}"

    def _records(self, f) -> Iterator[tuple]:
        offset = len(MAGIC)
        f.seek(offset)
        while True:
            head = f.read(9)
            if len(head) < 9:
                self.truncated_at = offset
                return
            opcode = head[0]
            length = _U64.unpack_from(head, 1)[0]
            if opcode == 0:
                raise BagCorruptError(f"{self._where(offset)}: invalid record opcode 0x00")
            if offset + 9 + length > self.size:
                if self.closed:  # the file ends with its footer: this length is damage, not a cut
                    raise BagCorruptError(f"{self._where(offset)}: record 0x{opcode:02x} claims "
                                          f"{length} bytes, past the end of the file")
                self.truncated_at = offset
                return
            body = f.read(length)
            if len(body) < length:
                self.truncated_at = offset
                return
            yield opcode, memoryview(body), offset
            offset += 9 + length
            if opcode == OP_FOOTER:
                if f.read(len(MAGIC)) != MAGIC:
                    raise BagCorruptError(f"{self._where(offset)}: footer not followed by the MCAP magic")
                self.complete = True
                return

    def _inner(self, opcode, body, offset):
        try:
            if opcode == OP_SCHEMA:
                s = _parse_schema(body)
                self.schemas[s.id] = s
            elif opcode == OP_CHANNEL:
                c = _parse_channel(body)
                self.channels[c.id] = c
            elif opcode == OP_MESSAGE:
                cid, seq, log_t, pub_t = _MSG_HEAD.unpack_from(body, 0)
                return cid, seq, log_t, pub_t, bytes(body[_MSG_HEAD.size:])
        except (struct.error, ValueError, UnicodeDecodeError) as exc:
            raise BagCorruptError(f"{self._where(offset)}: malformed record 0x{opcode:02x} ({exc})") from None
        return None

    def raw_messages(self) -> Iterator[tuple]:
        """(channel_id, sequence, log_time_ns, publish_time_ns, data), schemas and channels
        being collected on the way."""
        with open(self.path, "rb") as f:
            for opcode, body, offset in self._records(f):
                if opcode == OP_CHUNK:
                    yield from self._chunk(body, offset)
                elif opcode in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                    m = self._inner(opcode, body, offset)
                    if m is not None:
                        yield m
                elif opcode == OP_METADATA:
                    try:
                        name, pos = _string(body, 0)
                        md, _ = _map(body, pos)
                    except (struct.error, ValueError, UnicodeDecodeError) as exc:
                        raise BagCorruptError(
                            f"{self._where(offset)}: malformed metadata record ({exc})") from None
                    self.metadata_records[name] = md
                elif opcode == OP_HEADER:
                    try:
                        profile, pos = _string(body, 0)
                        library, _ = _string(body, pos)
                    except (struct.error, ValueError, UnicodeDecodeError):
                        raise BagCorruptError(f"{self._where(offset)}: malformed header record") from None
                    self.header = (profile, library)

    def _chunk(self, body, offset):
        where = self._where(offset)
        try:
            start, end, usize, ucrc = _CHUNK_HEAD.unpack_from(body, 0)
            compression, pos = _string(body, _CHUNK_HEAD.size)
            n = _U64.unpack_from(body, pos)[0]
            pos += 8
            if pos + n > len(body):
                raise ValueError("chunk data runs past the end of the record")
            data = body[pos:pos + n]
        except (struct.error, ValueError, UnicodeDecodeError) as exc:
            raise BagCorruptError(f"{where}: malformed chunk ({exc})") from None
        try:
            raw = _decompress(compression, bytes(data), usize, where)
        except BagError:
            raise
        except Exception as exc:  # zstd/lz4 raise their own error types
            raise BagCorruptError(f"{where}: chunk does not decompress ({exc})") from None
        if len(raw) != usize:
            raise BagCorruptError(f"{where}: chunk holds {len(raw)} bytes, its header says {usize}")
        if ucrc and zlib.crc32(raw) != ucrc:
            raise BagCorruptError(f"{where}: chunk CRC mismatch")
        self.chunks += 1
        raw = memoryview(raw)
        pos = 0
        while pos < len(raw):
            if pos + 9 > len(raw):
                raise BagCorruptError(f"{where}: record header cut inside the chunk")
            opcode = raw[pos]
            length = _U64.unpack_from(raw, pos + 1)[0]
            if pos + 9 + length > len(raw):
                raise BagCorruptError(f"{where}: record 0x{opcode:02x} runs past the end of the chunk")
            m = self._inner(opcode, raw[pos + 9:pos + 9 + length], offset)
            if m is not None:
                yield m
            pos += 9 + length


def _find_files(path: Path):
    """(bag_dir or None, metadata or None, [mcap paths]) for a path given as a bag."""
    if not path.exists():
        raise BagNotFoundError(f"{path}: no such bag (directory or .mcap file)")
    if path.is_file():
        if path.name == METADATA_FILENAME:
            return _find_files(path.parent)
        return None, None, [path]
    md_path = path / METADATA_FILENAME
    if md_path.is_file():
        md = BagMetadata.read(path)
        if md.storage_identifier != "mcap":
            raise NotABagError(f"{path}: storage_identifier is {md.storage_identifier!r}; "
                               "only 'mcap' bags are supported")
        files = []
        for rel in md.relative_file_paths:
            f = path / rel
            if not f.is_file():
                raise BagCorruptError(f"{path}: metadata.yaml lists {rel}, which is missing")
            files.append(f)
        if not files:
            raise BagCorruptError(f"{path}: metadata.yaml lists no storage files")
        return path, md, files
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise NotABagError(f"{path}: not a bag (no metadata.yaml and no .mcap file)")
    return path, None, files


class BagReader:
    """Read a bag (see module doc).

    :param path: bag directory or .mcap file.
    :param allow_truncated: if False, a file without footer raises BagTruncatedError on open.

    `metadata` is metadata.yaml when present, else rebuilt from the files (`scan()`);
    `truncated` lists the files that end before their footer.
    """

    def __init__(self, path, allow_truncated=True):
        self.path = Path(path)
        self.bag_dir, self._yaml_metadata, self.files = _find_files(self.path)
        self.truncated = [f for f in self.files if not self._has_footer(f)]
        if self.truncated and not allow_truncated:
            names = ", ".join(str(f) for f in self.truncated)
            raise BagTruncatedError(
                f"{names}: truncated (no MCAP footer; the recorder did not close it). "
                f"Run `deform-sim bag repair {self.bag_dir or self.path}` to recover the complete chunks")
        self._scanned = None

    @staticmethod
    def _has_footer(path: Path) -> bool:
        return has_footer(path)

    @property
    def metadata(self) -> BagMetadata:
        if self._yaml_metadata is not None:
            md = self._yaml_metadata
            md.bag_size = sum(f.stat().st_size for f in self.files)
            return md
        return self.scan()

    @property
    def has_metadata_yaml(self) -> bool:
        return self._yaml_metadata is not None

    @property
    def topics(self) -> dict:
        """topic -> TopicInfo."""
        return {t.name: t for t in self.metadata.topics}

    def scan(self) -> BagMetadata:
        """Metadata rebuilt by reading every message in the files (counts, times, topics)."""
        if self._scanned is not None:
            return self._scanned
        topics, files = {}, []
        first = last = None
        total = 0
        custom, distro = {}, "jazzy"
        for path in self.files:
            scan = McapScan(path)
            f_first = f_last = None
            f_count = 0
            for cid, _seq, log_t, _pub, _data in scan.raw_messages():
                ch = scan.channels.get(cid)
                if ch is None:
                    raise BagCorruptError(f"{path}: message on unknown channel {cid}")
                t = topics.get(ch.topic)
                if t is None:
                    t = topics[ch.topic] = self._topic_info(scan, ch)
                t.message_count += 1
                f_count += 1
                f_first = log_t if f_first is None else min(f_first, log_t)
                f_last = log_t if f_last is None else max(f_last, log_t)
            for ch in scan.channels.values():  # topics without messages
                if ch.topic not in topics:
                    topics[ch.topic] = self._topic_info(scan, ch)
            custom = dict(scan.metadata_records.get("deform_sim_ros.custom_data", custom))
            stored = scan.metadata_records.get("rosbag2", {}).get("serialized_metadata")
            if stored:
                import yaml

                try:
                    node = BagMetadata.from_node(yaml.safe_load(stored), f"{path} rosbag2 record")
                    custom, distro = node.custom_data, node.ros_distro or distro
                except (BagError, yaml.YAMLError):
                    pass
            files.append(FileInfo(path.name, f_first or 0,
                                  (f_last - f_first) if f_first is not None else 0, f_count))
            total += f_count
            if f_first is not None:
                first = f_first if first is None else min(first, f_first)
                last = f_last if last is None else max(last, f_last)
        md = BagMetadata(topics=list(topics.values()), files=files, starting_time_ns=first or 0,
                         duration_ns=(last - first) if first is not None else 0,
                         message_count=total, custom_data=custom, ros_distro=distro)
        md.bag_size = sum(f.stat().st_size for f in self.files)
        self._scanned = md
        return md

    @staticmethod
    def _topic_info(scan: McapScan, ch: Channel) -> TopicInfo:
        schema = scan.schemas.get(ch.schema_id)
        try:
            profiles = qos_mod.loads(ch.metadata.get("offered_qos_profiles", ""))
        except Exception:
            profiles = []
        return TopicInfo(name=ch.topic, type=schema.name if schema else "",
                         serialization_format=ch.message_encoding,
                         offered_qos_profiles=profiles,
                         type_description_hash=ch.metadata.get("topic_type_hash", ""))

    def messages(self, topics=None, start_ns: Optional[int] = None,
                 end_ns: Optional[int] = None) -> Iterator[BagMessage]:
        """Stored messages in file order, optionally only `topics` and log times in
        [start_ns, end_ns)."""
        wanted = set(topics) if topics else None
        for path in self.files:
            scan = McapScan(path)
            names = {}
            for cid, seq, log_t, pub_t, data in scan.raw_messages():
                entry = names.get(cid)
                if entry is None:
                    ch = scan.channels.get(cid)
                    if ch is None:
                        raise BagCorruptError(f"{path}: message on unknown channel {cid}")
                    schema = scan.schemas.get(ch.schema_id)
                    entry = names[cid] = (ch.topic, schema.name if schema else "")
                topic, type_name = entry
                if wanted is not None and topic not in wanted:
                    continue
                if start_ns is not None and log_t < start_ns:
                    continue
                if end_ns is not None and log_t >= end_ns:
                    continue
                yield BagMessage(topic, type_name, data, log_t, pub_t, seq)

    def __iter__(self):
        return self.messages()

    def schemas(self) -> dict:
        """type -> ros2msg definition text (from the first file)."""
        scan = McapScan(self.files[0])
        for _ in scan.raw_messages():
            pass
        return {s.name: s.data.decode("utf-8", "replace") for s in scan.schemas.values()}
