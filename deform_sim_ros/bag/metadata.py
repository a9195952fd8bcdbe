"""metadata.yaml of a rosbag2 bag, version 9, as rosbag2 Jazzy writes it.

Layout (yaml-cpp block style, see `_yaml`)::

    rosbag2_bagfile_information:
      version: 9
      storage_identifier: mcap
      duration: {nanoseconds: N}
      starting_time: {nanoseconds_since_epoch: N}
      message_count: N
      topics_with_message_count:
        - topic_metadata: {name, type, serialization_format, offered_qos_profiles: [profile...],
                           type_description_hash}
          message_count: N
      compression_format: ""
      compression_mode: ""
      relative_file_paths: [file...]
      files:
        - {path, starting_time: {nanoseconds_since_epoch}, duration: {nanoseconds}, message_count}
      custom_data: ~ | {key: value}
      ros_distro: jazzy

Times are nanoseconds (log time = receive time, since the UNIX epoch for recorded sessions);
duration is last minus first log time. Versions 4-8 are read as well (their QoS is a string).
"""
from dataclasses import dataclass, field
from pathlib import Path

from . import _yaml, qos as qos_mod
from .errors import BagCorruptError

METADATA_FILENAME = "metadata.yaml"
VERSION = 9
ROOT_KEY = "rosbag2_bagfile_information"


@dataclass
class TopicInfo:
    """One topic of a bag: name, type ('pkg/msg/Type'), QoS offered by its publishers."""
    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


@dataclass
class FileInfo:
    """One storage file: relative path, first log time (ns), duration (ns), message count."""
    path: str
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0


@dataclass
class BagMetadata:
    """The content of metadata.yaml (and of the MCAP `rosbag2` metadata record)."""
    topics: list = field(default_factory=list)
    files: list = field(default_factory=list)
    starting_time_ns: int = 0
    duration_ns: int = 0
    message_count: int = 0
    version: int = VERSION
    storage_identifier: str = "mcap"
    compression_format: str = ""
    compression_mode: str = ""
    custom_data: dict = field(default_factory=dict)
    ros_distro: str = "jazzy"
    bag_size: int = 0  # bytes on disk; not stored in metadata.yaml

    @property
    def relative_file_paths(self) -> list:
        return [f.path for f in self.files]

    def topic(self, name: str):
        """The TopicInfo called `name`, or None."""
        for t in self.topics:
            if t.name == name:
                return t
        return None

    # ---- writing -------------------------------------------------------------------------
    def to_node(self) -> dict:
        """The mapping that yaml-cpp encodes for rosbag2_storage::BagMetadata (version 9)."""
        return {
            "version": VERSION,
            "storage_identifier": self.storage_identifier,
            "duration": {"nanoseconds": int(self.duration_ns)},
            "starting_time": {"nanoseconds_since_epoch": int(self.starting_time_ns)},
            "message_count": int(self.message_count),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.serialization_format,
                        "offered_qos_profiles": [qos_mod.validate(dict(p))
                                                 for p in t.offered_qos_profiles],
                        "type_description_hash": t.type_description_hash,
                    },
                    "message_count": int(t.message_count),
                }
                for t in self.topics
            ],
            "compression_format": self.compression_format,
            "compression_mode": self.compression_mode,
            "relative_file_paths": self.relative_file_paths,
            "files": [
                {
                    "path": f.path,
                    "starting_time": {"nanoseconds_since_epoch": int(f.starting_time_ns)},
                    "duration": {"nanoseconds": int(f.duration_ns)},
                    "message_count": int(f.message_count),
                }
                for f in self.files
            ],
            "custom_data": {str(k): str(v) for k, v in self.custom_data.items()} or None,
            "ros_distro": self.ros_distro,
        }

    def to_yaml(self) -> str:
        """metadata.yaml text."""
        return _yaml.dump({ROOT_KEY: self.to_node()})

    def serialized(self) -> str:
        """The `serialized_metadata` string of the MCAP `rosbag2` metadata record."""
        return _yaml.dump(self.to_node())

    def write(self, bag_dir) -> Path:
        """Write `bag_dir/metadata.yaml` atomically (temp file + rename) and return its path."""
        path = Path(bag_dir) / METADATA_FILENAME
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(self.to_yaml(), encoding="utf-8")
        tmp.replace(path)
        return path

    # ---- reading -------------------------------------------------------------------------
    @classmethod
    def from_node(cls, node, where="metadata") -> "BagMetadata":
        """Decode the inner mapping (versions 4-9); BagCorruptError names the bad key."""
        def need(mapping, key, ctx):
            if not isinstance(mapping, dict) or key not in mapping:
                raise BagCorruptError(f"{where}: missing key {ctx}{key}")
            return mapping[key]

        try:
            version = int(need(node, "version", ""))
            topics = []
            for i, entry in enumerate(need(node, "topics_with_message_count", "") or []):
                tm = need(entry, "topic_metadata", f"topics_with_message_count[{i}].")
                raw_qos = tm.get("offered_qos_profiles", [])
                if isinstance(raw_qos, str):
                    profiles = qos_mod.loads(raw_qos)
                else:
                    profiles = [qos_mod.from_legacy(p) for p in (raw_qos or [])]
                topics.append(TopicInfo(
                    name=str(need(tm, "name", f"topics_with_message_count[{i}].topic_metadata.")),
                    type=str(need(tm, "type", f"topics_with_message_count[{i}].topic_metadata.")),
                    serialization_format=str(tm.get("serialization_format", "cdr")),
                    offered_qos_profiles=profiles,
                    type_description_hash=str(tm.get("type_description_hash") or ""),
                    message_count=int(entry.get("message_count", 0)),
                ))
            files = []
            for i, f in enumerate(node.get("files") or []):
                files.append(FileInfo(
                    path=str(need(f, "path", f"files[{i}].")),
                    starting_time_ns=int((f.get("starting_time") or {}).get("nanoseconds_since_epoch", 0)),
                    duration_ns=int((f.get("duration") or {}).get("nanoseconds", 0)),
                    message_count=int(f.get("message_count", 0)),
                ))
            if not files:
                files = [FileInfo(path=str(p)) for p in (node.get("relative_file_paths") or [])]
            return cls(
                version=version,
                storage_identifier=str(need(node, "storage_identifier", "")),
                duration_ns=int(need(node, "duration", "")["nanoseconds"]),
                starting_time_ns=int(need(node, "starting_time", "")["nanoseconds_since_epoch"]),
                message_count=int(need(node, "message_count", "")),
                topics=topics,
                files=files,
                compression_format=str(node.get("compression_format") or ""),
                compression_mode=str(node.get("compression_mode") or ""),
                custom_data={str(k): str(v) for k, v in (node.get("custom_data") or {}).items()},
                ros_distro=str(node.get("ros_distro") or ""),
            )
        except BagCorruptError:
            raise
        except (TypeError, ValueError, KeyError, AttributeError) as exc:
            raise BagCorruptError(f"{where}: malformed ({type(exc).__name__}: {exc})") from None

    @classmethod
    def from_yaml(cls, text: str, where="metadata.yaml") -> "BagMetadata":
        import yaml

        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise BagCorruptError(f"{where}: not valid YAML ({exc})".replace("\n", " ")) from None
        if not isinstance(doc, dict) or ROOT_KEY not in doc:
            raise BagCorruptError(f"{where}: no '{ROOT_KEY}' mapping at the top")
        return cls.from_node(doc[ROOT_KEY], where)

    @classmethod
    def read(cls, bag_dir) -> "BagMetadata":
        """Parse `bag_dir/metadata.yaml`."""
        path = Path(bag_dir) / METADATA_FILENAME
        try:
            text = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise BagCorruptError(f"{path}: not a text file") from None
        return cls.from_yaml(text, str(path))
