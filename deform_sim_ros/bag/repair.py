"""Repair a bag whose recorder was killed: keep every complete chunk, rewrite metadata.yaml.

`repair(bag)` reads each .mcap file of the bag record by record (see `reader.McapScan`). A file
that ends before its footer is rewritten, next to the original, into a complete MCAP file
(same schemas, channels with their metadata, messages bit for bit, new chunks, summary, footer,
`rosbag2` metadata record) that then replaces the original; with `keep_original` the original
is kept as `<name>.mcap.truncated`. A rewritten file carries a metadata record
`deform_sim_ros.repair` (original_bytes, kept_bytes, dropped_bytes, messages, repaired_at_utc),
so that `bag info` and `bag resim` can say that the recording it holds was cut. Files that are
complete and sound are left untouched. A file with damaged chunks (CRC mismatch, a chunk that does
not decompress or whose records do not parse: `BagReader.verify`) is rewritten the same way with
every chunk that passes its check, messages bit for bit, and without the damaged ones (the
repair record lists them: `dropped_chunks`, `dropped_messages`, `dropped_chunk_offsets`); with
`keep_original` the original stays as `<name>.mcap.corrupt`. metadata.yaml is then rebuilt from
what the files hold. Only files inside the bag directory are written.
"""
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from mcap.writer import CompressionType, IndexType, Writer as McapWriter

from .errors import BagError, BagNotFoundError, NotABagError
from .metadata import METADATA_FILENAME, BagMetadata
from .reader import REPAIR_RECORD, BagReader, McapScan, has_footer
from .writer import CUSTOM_DATA_RECORD, DEFAULT_CHUNK_INTERVAL_S, DEFAULT_CHUNK_SIZE, LIBRARY, _FdSink


@dataclass
class RepairReport:
    """What `repair` did: files rewritten, bytes dropped from their tails, messages kept."""
    bag_dir: Path
    rewritten: list = field(default_factory=list)
    dropped_bytes: int = 0
    dropped_chunks: list = field(default_factory=list)   # BagReader.verify() entries left out
    metadata: BagMetadata = None

    def summary(self) -> str:
        md = self.metadata
        what = (f"rewrote {', '.join(p.name for p in self.rewritten)} "
                f"(dropped an incomplete tail of {self.dropped_bytes} bytes"
                + (f" and {len(self.dropped_chunks)} corrupt chunk(s) holding "
                   f"{sum(c['messages'] for c in self.dropped_chunks)} messages, at bytes "
                   f"{', '.join(str(c['offset']) for c in self.dropped_chunks)}" if self.dropped_chunks else "")
                + ")") if self.rewritten else "all files complete and sound"
        return (f"{self.bag_dir}: {what}; metadata.yaml written: {md.message_count} messages on "
                f"{len(md.topics)} topics, {md.duration_ns / 1e9:.3f} s")


def _rewrite(src: Path, keep_original: bool, suffix: str = ".truncated"):
    """Rewrite one truncated or damaged file in place, keeping every chunk that passes its check;
    returns (bytes dropped from its tail, damaged chunks left out)."""
    scan = McapScan(src, skip_corrupt=True)
    tmp = src.with_name(src.name + ".repair.tmp")
    if tmp.exists():
        tmp.unlink()
    sink = _FdSink(tmp)
    w = McapWriter(sink, chunk_size=2**62, compression=CompressionType.ZSTD,
                   index_types=IndexType.ALL, enable_crcs=True)
    w.start(profile="ros2", library=LIBRARY)
    schema_ids, channel_ids = {}, {}

    def ensure_channel(cid):
        ch = scan.channels[cid]
        if ch.schema_id not in schema_ids:
            s = scan.schemas.get(ch.schema_id)
            schema_ids[ch.schema_id] = 0 if s is None else w.register_schema(s.name, s.encoding, s.data)
        channel_ids[cid] = w.register_channel(ch.topic, ch.message_encoding, schema_ids[ch.schema_id],
                                              dict(ch.metadata))

    pending, first, last, count = 0, None, None, 0
    topic_counts = {}
    custom_written = False
    interval = int(DEFAULT_CHUNK_INTERVAL_S * 1e9)
    chunk_first = None
    try:
        for cid, seq, log_t, pub_t, data in scan.raw_messages():
            if not custom_written and CUSTOM_DATA_RECORD in scan.metadata_records:
                w.add_metadata(CUSTOM_DATA_RECORD, scan.metadata_records[CUSTOM_DATA_RECORD])
                custom_written = True
            if cid not in channel_ids:
                if cid not in scan.channels:
                    raise BagError(f"{src}: message on unknown channel {cid}")
                ensure_channel(cid)
            w.add_message(channel_ids[cid], log_t, data, pub_t, seq)
            count += 1
            topic_counts[cid] = topic_counts.get(cid, 0) + 1
            first = log_t if first is None else min(first, log_t)
            last = log_t if last is None else max(last, log_t)
            chunk_first = log_t if chunk_first is None else chunk_first
            pending += len(data) + 31
            if pending >= DEFAULT_CHUNK_SIZE or log_t - chunk_first >= interval:
                w.flush()
                pending, chunk_first = 0, None
        for cid in scan.channels:
            if cid not in channel_ids:
                ensure_channel(cid)
        w.flush()
        size = src.stat().st_size
        kept = scan.truncated_at if scan.truncated_at is not None else size
        bad = scan.bad_chunks
        w.add_metadata(REPAIR_RECORD, {
            "original_bytes": str(size), "kept_bytes": str(kept), "dropped_bytes": str(size - kept),
            "messages": str(count), "dropped_chunks": str(len(bad)),
            "dropped_messages": str(sum(c["messages"] for c in bad)),
            "dropped_chunk_offsets": ",".join(str(c["offset"]) for c in bad),
            "repaired_at_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        w.finish()
        sink.fsync()
    except BaseException:
        sink.close()
        tmp.unlink(missing_ok=True)
        raise
    sink.close()
    dropped = src.stat().st_size - (scan.truncated_at or src.stat().st_size)
    if keep_original:
        os.replace(src, src.with_name(src.name + suffix))
    os.replace(tmp, src)
    return dropped, bad


def repair(bag, keep_original=False) -> RepairReport:
    """Make `bag` (a directory) a complete bag again; see module doc."""
    bag = Path(bag)
    if not bag.exists():
        raise BagNotFoundError(f"{bag}: no such bag directory")
    if bag.is_file():
        bag = bag.parent
    files = sorted(bag.glob("*.mcap"))
    if (bag / METADATA_FILENAME).is_file():
        try:
            listed = [bag / p for p in BagMetadata.read(bag).relative_file_paths]
            files = [f for f in listed if f.is_file()] or files
        except BagError:
            pass  # unreadable metadata.yaml: rebuilt from the files below
    if not files:
        raise NotABagError(f"{bag}: not a bag (no .mcap file to repair)")
    report = RepairReport(bag_dir=bag)
    for f in files:
        closed = has_footer(f)
        if closed:
            check = McapScan(f, skip_corrupt=True)
            for _ in check.raw_messages():
                pass
            if not check.bad_chunks:
                continue
        dropped, bad = _rewrite(f, keep_original, ".truncated" if not closed else ".corrupt")
        report.dropped_bytes += dropped
        report.dropped_chunks += bad
        report.rewritten.append(f)
    md_path = bag / METADATA_FILENAME
    if md_path.exists():
        md_path.unlink()
    reader = BagReader(bag)
    md = reader.scan()
    md.write(bag)
    report.metadata = md
    return report
