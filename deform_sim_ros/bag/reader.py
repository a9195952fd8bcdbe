"""BagReader: messages of a rosbag2 MCAP bag, including one whose writer was killed.

A bag is a directory with metadata.yaml and the .mcap files it lists, a directory with .mcap
files but no metadata.yaml (a recorder that did not close), or a single .mcap file. The MCAP
file is read record by record from the start (no summary needed): records are length-prefixed,
so a file cut anywhere yields every record before the cut, in particular every complete chunk.
A file that ends before its footer is *truncated* (`BagReader.truncated`); damage inside a
complete record (bad CRC, undecodable chunk, impossible opcode, in a closed file a length past
its end) is *corrupt* (BagCorruptError). A chunk's messages are handed out only once the whole
chunk has been checked (it decompresses to its stated size, its CRC matches, its records parse),
so a reader never passes on part of a damaged chunk. With ``skip_corrupt`` a damaged chunk is
left out instead of raising, and listed (`McapScan.bad_chunks`, `BagReader.verify()`: its byte
offset, log-time range, the messages its message indexes count, and why).
Messages come out in file order, which for our writer is log-time order; data is the
serialized CDR exactly as stored.

`BagReader.content()` says what the files really hold (counts and times from each closed file's
MCAP summary statistics, from the records of a truncated one) and `incomplete()` why that may be
less than the recording was: a truncated file, a file rebuilt by `repair` (its
`deform_sim_ros.repair` metadata record), no metadata.yaml, or a metadata.yaml whose counts
disagree with the files.
"""
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

REPAIR_RECORD = "deform_sim_ros.repair"  # metadata record `repair` puts in a file it rebuilt

from .errors import BagCorruptError, BagError, BagNotFoundError, BagTruncatedError, NotABagError
from .metadata import METADATA_FILENAME, BagMetadata, FileInfo, TopicInfo
from . import qos as qos_mod

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F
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

    def __init__(self, path, skip_corrupt: bool = False):
        self.path = Path(path)
        self.skip_corrupt = skip_corrupt
        self.bad_chunks = []      # with skip_corrupt: one dict per damaged chunk left out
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
            bad = None
            for opcode, body, offset in self._records(f):
                if opcode != OP_MESSAGE_INDEX:
                    bad = None
                if opcode == OP_CHUNK:
                    try:
                        records = self._chunk(body, offset)
                    except BagCorruptError as exc:
                        if not self.skip_corrupt:
                            raise
                        bad = self._bad_chunk(body, offset, exc)
                        continue
                    yield from records
                elif opcode == OP_MESSAGE_INDEX:
                    if bad is not None:         # the index after a bad chunk counts its messages
                        try:
                            n = _U32.unpack_from(body, 2)[0]
                            bad["messages"] += n // 16
                        except struct.error:
                            pass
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

    def _bad_chunk(self, body, offset, exc) -> dict:
        try:
            start, end = struct.unpack_from("<QQ", body, 0)
        except struct.error:
            start = end = None
        where = self._where(offset)
        reason = str(exc)
        reason = reason[len(where) + 2:] if reason.startswith(where + ": ") else reason
        entry = {"file": self.path.name, "offset": offset, "length": 9 + len(body), "start_ns": start,
                 "end_ns": end, "messages": 0, "reason": reason}
        self.bad_chunks.append(entry)
        return entry

    def _chunk(self, body, offset) -> list:
        """The message tuples of one chunk, after checking all of it (BagCorruptError if not)."""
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
        raw = memoryview(raw)
        pos = 0
        out = []
        while pos < len(raw):
            if pos + 9 > len(raw):
                raise BagCorruptError(f"{where}: record header cut inside the chunk")
            opcode = raw[pos]
            length = _U64.unpack_from(raw, pos + 1)[0]
            if pos + 9 + length > len(raw):
                raise BagCorruptError(f"{where}: record 0x{opcode:02x} runs past the end of the chunk")
            m = self._inner(opcode, raw[pos + 9:pos + 9 + length], offset)
            if m is not None:
                out.append(m)
            pos += 9 + length
        self.chunks += 1
        return out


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
            f_first, f_last, f_count = self._count_records(scan, path, topics)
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

    def content(self) -> BagMetadata:
        """What the files hold (see module doc): a closed file of a bag with metadata.yaml is
        read from its summary (cheap), any other file record by record (which also checks
        every chunk's CRC). Also sets `file_states`."""
        if getattr(self, "_content", None) is not None:
            return self._content
        topics, files, states = {}, [], []
        first = last = None
        for path in self.files:
            state = self._file_content(path, topics)
            states.append(state)
            fi = state["file"]
            files.append(fi)
            if fi.message_count:
                first = fi.starting_time_ns if first is None else min(first, fi.starting_time_ns)
                end = fi.starting_time_ns + fi.duration_ns
                last = end if last is None else max(last, end)
        base = self._yaml_metadata
        md = BagMetadata(topics=list(topics.values()), files=files, starting_time_ns=first or 0,
                         duration_ns=(last - first) if first is not None else 0,
                         message_count=sum(f.message_count for f in files),
                         custom_data=dict(base.custom_data) if base else {},
                         ros_distro=(base.ros_distro if base else "") or "jazzy")
        md.bag_size = sum(f.stat().st_size for f in self.files)
        self.file_states, self._content = states, md
        return md

    def _file_content(self, path: Path, topics: dict) -> dict:
        """Count one file's messages per topic into `topics`; returns its state: FileInfo,
        complete, truncated_at, size, repair record."""
        size = path.stat().st_size
        # a closed file of a bag with metadata.yaml: its summary; without metadata.yaml (the
        # bag was not closed normally) every record is read, which also checks every chunk
        if has_footer(path) and self._yaml_metadata is not None:
            from mcap.reader import make_reader

            try:
                with open(path, "rb") as f:
                    reader = make_reader(f)
                    summary = reader.get_summary()
                    repair_rec = next((dict(m.metadata) for m in reader.iter_metadata()
                                       if m.name == REPAIR_RECORD), None)
            except Exception as exc:  # the mcap package raises its own types
                raise BagCorruptError(f"{path}: unreadable MCAP summary ({type(exc).__name__}: {exc})") from None
            stats = summary.statistics if summary is not None else None
            if stats is not None:
                for cid, ch in summary.channels.items():
                    schema = summary.schemas.get(ch.schema_id)
                    t = topics.get(ch.topic)
                    if t is None:
                        try:
                            profiles = qos_mod.loads(ch.metadata.get("offered_qos_profiles", ""))
                        except Exception:
                            profiles = []
                        t = topics[ch.topic] = TopicInfo(
                            name=ch.topic, type=schema.name if schema else "",
                            serialization_format=ch.message_encoding, offered_qos_profiles=profiles,
                            type_description_hash=ch.metadata.get("topic_type_hash", ""))
                    t.message_count += stats.channel_message_counts.get(cid, 0)
                n = stats.message_count
                fi = FileInfo(path.name, stats.message_start_time if n else 0,
                              (stats.message_end_time - stats.message_start_time) if n else 0, n)
                return {"file": fi, "complete": True, "truncated_at": None, "size": size,
                        "repair": repair_rec}
        scan = McapScan(path, skip_corrupt=True)  # no footer (or no statistics): count the records
        # (of the chunks that pass their check: BagReader.verify names the others)
        f_first, f_last, count = self._count_records(scan, path, topics)
        fi = FileInfo(path.name, f_first or 0, (f_last - f_first) if f_first is not None else 0, count)
        return {"file": fi, "complete": scan.complete, "truncated_at": scan.truncated_at, "size": size,
                "repair": scan.metadata_records.get(REPAIR_RECORD)}

    def verify(self) -> list:
        """Read every chunk of every file and check it (decompression, size, CRC, records);
        one dict per damaged chunk (file, offset, length, start_ns, end_ns, messages, reason),
        [] for a sound bag. Damage to the record framing itself (a length or opcode) still
        raises BagCorruptError: nothing after it can be located."""
        out = []
        for path in self.files:
            scan = McapScan(path, skip_corrupt=True)
            for _ in scan.raw_messages():
                pass
            out += scan.bad_chunks
        self._bad_chunks = out
        return out

    def incomplete(self) -> list:
        """One sentence per reason the bag holds less than was recorded, or disagrees with its
        metadata.yaml; [] for a complete, consistent bag."""
        md = self.content()
        out = []
        for st in self.file_states:
            fi = st["file"]
            if not st["complete"]:
                out.append(f"{fi.path} is truncated: it ends at byte {st['size']} inside a record that "
                           f"starts at byte {st['truncated_at']}, with no summary or footer (the "
                           f"writer did not close it, or the file was cut); its {fi.message_count} messages are those of "
                           "its complete chunks, the rest of the recording is lost")
            rep = st["repair"]
            if rep:
                cut = str(rep.get("dropped_bytes", "?")) != "0" or str(rep.get("dropped_chunks", "0")) in ("0", "")
                out.append(f"{fi.path} was repaired by `deform-sim bag repair` "
                           f"({rep.get('repaired_at_utc', 'time unknown')}) from a "
                           + (f"truncated file of {rep.get('original_bytes', '?')} bytes: the "
                              f"{rep.get('dropped_bytes', '?')} bytes of its incomplete last record were "
                              f"dropped and what was recorded after the cut is not in the bag; it holds "
                              if cut else f"file of {rep.get('original_bytes', '?')} bytes with damaged chunks; it holds ")
                           + f"the {fi.message_count} messages of the chunks that passed their check"
                           + (f"; {rep.get('dropped_chunks')} chunk(s) that failed their check "
                              f"({rep.get('dropped_messages', '?')} messages, at bytes "
                              f"{rep.get('dropped_chunk_offsets', '?')}) were left out"
                              if str(rep.get("dropped_chunks", "0")) not in ("0", "") else ""))
        y = self._yaml_metadata
        if y is None:
            if self.bag_dir is not None:
                out.append("no metadata.yaml (the recorder did not close the bag)")
        else:
            stated = {t.name: t.message_count for t in y.topics}
            held = {t.name: t.message_count for t in md.topics}
            if (y.message_count, y.duration_ns) != (md.message_count, md.duration_ns) or \
                    any(stated.get(k, 0) != v for k, v in held.items()):
                out.append(f"metadata.yaml is stale: it says {y.message_count} messages over "
                           f"{y.duration_ns / 1e9:.3f} s; the files hold {md.message_count} over "
                           f"{md.duration_ns / 1e9:.3f} s")
        return out

    def _count_records(self, scan, path, topics):
        """Count every message record of ``scan`` into ``topics`` (name → TopicInfo, topics without
        messages added too); (first log time, last log time, count) of the file, None if empty."""
        first = last = None
        count = 0
        for cid, _seq, log_t, _pub, _data in scan.raw_messages():
            ch = scan.channels.get(cid)
            if ch is None:
                raise BagCorruptError(f"{path}: message on unknown channel {cid}")
            t = topics.get(ch.topic)
            if t is None:
                t = topics[ch.topic] = self._topic_info(scan, ch)
            t.message_count += 1
            count += 1
            first = log_t if first is None else min(first, log_t)
            last = log_t if last is None else max(last, log_t)
        for ch in scan.channels.values():  # topics without messages
            if ch.topic not in topics:
                topics[ch.topic] = self._topic_info(scan, ch)
        return first, last, count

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
                 end_ns: Optional[int] = None, skip_corrupt: bool = False) -> Iterator[BagMessage]:
        """Stored messages in file order, optionally only `topics` and log times in
        [start_ns, end_ns); with `skip_corrupt`, damaged chunks are left out (and listed in
        `skipped_chunks`) instead of raising."""
        wanted = set(topics) if topics else None
        self.skipped_chunks = []
        for path in self.files:
            scan = McapScan(path, skip_corrupt=skip_corrupt)
            scan.bad_chunks = self.skipped_chunks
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
