"""What a bag needs to be re-simulated: sim_node's scene and its state keyframes, as messages.

Two topics, relative to sim_node's namespace (``/robot1/deformable/scene`` under ``__ns:=/robot1``):

- ``deformable/scene`` (std_msgs/String; reliable, transient local, depth 1: a recorder started
  at any time gets it): a YAML document (:func:`scene_document`) with the scene file's text
  verbatim (``scene_yaml``), its SHA-256 (``scene_sha256``), the integrator settings the scene
  resolved to, and the node settings that re-simulation needs (steps per tick, probe radius,
  keyframe period, frame, t0). Published once at start-up.
- ``deformable/keyframe`` (std_msgs/Float64MultiArray; reliable, volatile): the simulation's
  whole state (core/keyframe.py) after a tick, with sim_node's step count and the stamp of that
  step, at the first tick and every ``keyframe_period_s``. One dimension, whose label lists the
  sections and their sizes (``deform_sim_ros/keyframe 1 node:6 meta:14 x:7686 ...``; node: sim_node's
  step s, the stamp sec and nanosec of step s, the steps of stamp time skipped so far, steps per
  tick, and why it was taken: 1 first tick, 2 after a reset, 0 periodic); ``data``
  is their concatenation, in that order (``ros2 topic echo`` shows the label).

Both are std_msgs types, so any rosbag2 recorder (``ros2 bag record -a``) and reader (rosbags,
MCAP viewers) handles them; nothing here needs rclpy.
"""
from __future__ import annotations

import hashlib
import struct

import numpy as np
import yaml

from .errors import BagCorruptError

SCENE_TOPIC = "deformable/scene"
KEYFRAME_TOPIC = "deformable/keyframe"
SCENE_TYPE = "std_msgs/msg/String"
KEYFRAME_TYPE = "std_msgs/msg/Float64MultiArray"
SCENE_FORMAT = "deform_sim_ros/scene 1"
KEYFRAME_LABEL = "deform_sim_ros/keyframe 1"
NODE_FIELDS = ("step", "sec", "nanosec", "skipped_steps", "steps_per_tick", "event")
EVENT_PERIODIC, EVENT_START, EVENT_RESET = 0, 1, 2   # why a keyframe was taken
ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"


class _Literal(str):
    pass


def _literal(dumper, data):
    return dumper.represent_scalar("tag:yaml.org,2002:str", data, style="|")


class _Dumper(yaml.SafeDumper):
    pass


_Dumper.add_representer(_Literal, _literal)


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def scene_document(scene_param: str, scene_path: str, scene_yaml: str, integrator: dict, node: dict) -> str:
    """The YAML text of a ``deformable/scene`` message."""
    doc = {"format": SCENE_FORMAT, "scene": scene_param, "scene_path": scene_path,
           "scene_sha256": sha256_text(scene_yaml), "integrator": integrator, "node": node,
           "scene_yaml": _Literal(scene_yaml if scene_yaml.endswith("\n") else scene_yaml + "\n")}
    return yaml.dump(doc, Dumper=_Dumper, sort_keys=False, allow_unicode=True, width=100)


def parse_scene_document(text: str, topic: str = SCENE_TOPIC) -> dict:
    """The mapping of a ``deformable/scene`` message; BagCorruptError if it is not one, or its
    scene text does not match its hash."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagCorruptError(f"{topic}: not YAML ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != SCENE_FORMAT or "scene_yaml" not in doc:
        raise BagCorruptError(f"{topic}: not a {SCENE_FORMAT!r} document")
    if sha256_text(doc["scene_yaml"]) != doc.get("scene_sha256"):
        raise BagCorruptError(f"{topic}: scene_yaml does not match its scene_sha256 {doc.get('scene_sha256')}")
    return doc


def _pad(off: int, n: int) -> int:
    return (-(off - 4)) % n


def encode_string(text: str) -> bytes:
    """CDR of std_msgs/String."""
    b = text.encode("utf-8") + b"\x00"
    return ENCAPSULATION_CDR_LE + struct.pack("<I", len(b)) + b


def decode_string(buf: bytes, topic: str = "message") -> str:
    try:
        if bytes(buf[:2]) != b"\x00\x01":
            raise ValueError(f"encapsulation {bytes(buf[:2]).hex()}; allowed little-endian CDR 0001")
        (n,) = struct.unpack_from("<I", buf, 4)
        if n < 1 or 8 + n > len(buf):
            raise ValueError(f"string length {n} does not fit {len(buf)} bytes")
        return bytes(buf[8:8 + n - 1]).decode("utf-8")
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise BagCorruptError(f"{topic}: not a std_msgs/String ({exc})") from None


def encode_keyframe(node: tuple, kf: dict, extra: dict | None = None) -> bytes:
    """CDR of the ``deformable/keyframe`` Float64MultiArray: ``node`` (NODE_FIELDS), the sections
    of a core keyframe, then ``extra`` sections (sim_node: ``anchors``, the time anchors since the
    previous keyframe as step, sec, nanosec, skipped_steps quadruples)."""
    items = list(kf.items()) + list((extra or {}).items())
    parts = [("node", np.asarray(node, dtype=np.float64))] + [(k, np.asarray(v, dtype=np.float64).ravel())
                                                              for k, v in items]
    label = " ".join([KEYFRAME_LABEL] + [f"{k}:{a.size}" for k, a in parts])
    n = sum(a.size for _, a in parts)
    lb = label.encode("utf-8") + b"\x00"
    out = bytearray(ENCAPSULATION_CDR_LE)
    out += struct.pack("<I", 1) + struct.pack("<I", len(lb)) + lb
    out += b"\x00" * _pad(len(out), 4)
    out += struct.pack("<III", n, n, 0) + struct.pack("<I", n)
    out += b"\x00" * _pad(len(out), 8)
    out += np.concatenate([a for _, a in parts]).astype("<f8").tobytes()
    return bytes(out)


def decode_keyframe(buf: bytes, topic: str = KEYFRAME_TOPIC):
    """(node fields dict, core keyframe dict) of a ``deformable/keyframe`` message (extra sections,
    such as ``anchors``, are in the dict too; core.keyframe.restore ignores them)."""
    try:
        if bytes(buf[:2]) != b"\x00\x01":
            raise ValueError(f"encapsulation {bytes(buf[:2]).hex()}; allowed little-endian CDR 0001")
        (ndim,) = struct.unpack_from("<I", buf, 4)
        if ndim != 1:
            raise ValueError(f"{ndim} dimensions; allowed 1")
        (ln,) = struct.unpack_from("<I", buf, 8)
        label = bytes(buf[12:12 + ln - 1]).decode("utf-8")
        off = 12 + ln
        off += _pad(off, 4)
        size, _stride, _offset, n = struct.unpack_from("<IIII", buf, off)
        off += 16
        off += _pad(off, 8)
        if off + 8 * n > len(buf) or size != n:
            raise ValueError(f"{n} values do not fit {len(buf)} bytes")
        data = np.frombuffer(buf, dtype="<f8", count=n, offset=off).astype(np.float64)
        words = label.split(" ")
        if " ".join(words[:2]) != KEYFRAME_LABEL:
            raise ValueError(f"label {label[:40]!r}; allowed one starting {KEYFRAME_LABEL!r}")
        out, pos = {}, 0
        for w in words[2:]:
            name, k = w.rsplit(":", 1)
            k = int(k)
            out[name] = data[pos:pos + k]
            pos += k
        if pos != n:
            raise ValueError(f"sections hold {pos} values, data {n}")
    except (struct.error, ValueError, UnicodeDecodeError) as exc:
        raise BagCorruptError(f"{topic}: not a keyframe ({exc})") from None
    node = out.pop("node", None)
    if node is None or node.size != len(NODE_FIELDS):
        raise BagCorruptError(f"{topic}: no node section of {len(NODE_FIELDS)} values")
    return dict(zip(NODE_FIELDS, (int(v) for v in node))), out
