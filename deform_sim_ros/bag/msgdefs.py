"""Message definitions and type hashes, from the .msg and .json files the interface packages ship.

The MCAP `ros2msg` schema of a type is what rosbag2_storage_mcap's message definition cache
builds: the type's .msg text, then for every nested type (depth first, each package's
dependencies in sorted order, each type once) a newline, a line of 80 '=', a line
`MSG: pkg/Type` and that type's .msg text. The type hash (`RIHS01_...`) is read from the
`<Type>.json` that rosidl generates next to the .msg file.

Files are found in `<prefix>/share/<pkg>/msg/` through the ament index when it is set up, else
next to the Python package (the layout of the ROS wheels and of a ROS install alike). No rclpy.
"""
import functools
import importlib.util
import json
import os
import re
import sys
from pathlib import Path

from .errors import BagError

SEPARATOR = "=" * 80
PRIMITIVE_TYPES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
})
_TYPE_RE = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:(msg|srv|action)/)?([a-zA-Z][a-zA-Z0-9_]*)$")
# As rosbag2_storage_mcap: the first word of a line is a field type ("pkg/Type[] name").
_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")


class MessageDefinitionError(BagError):
    """A type name that is malformed, or whose .msg/.json file cannot be found."""


def split_type(type_name: str):
    """(package, namespace, name) of 'pkg/msg/Type' or 'pkg/Type'."""
    m = _TYPE_RE.match(type_name or "")
    if not m:
        raise MessageDefinitionError(
            f"type {type_name!r}: expected 'package/msg/Type' or 'package/Type'")
    return m.group(1), m.group(2) or "msg", m.group(3)


def normalize_type(type_name: str) -> str:
    """'pkg/msg/Type' for 'pkg/Type' or 'pkg/msg/Type'."""
    pkg, ns, name = split_type(type_name)
    return f"{pkg}/{ns}/{name}"


@functools.lru_cache(maxsize=None)
def share_dir(package: str) -> Path:
    """The package's share directory (`<prefix>/share/<package>`)."""
    candidates = []
    if os.environ.get("AMENT_PREFIX_PATH"):
        try:
            from ament_index_python.packages import get_package_share_directory

            candidates.append(Path(get_package_share_directory(package)))
        except Exception:  # not in the index: try the other layouts
            pass
    spec = importlib.util.find_spec(package)
    if spec is not None and spec.submodule_search_locations:
        for loc in spec.submodule_search_locations:
            # <prefix>/lib/pythonX.Y/site-packages/<package> -> <prefix>/share/<package>
            here = Path(loc).resolve()
            for up in here.parents:
                candidates.append(up / "share" / package)
                if up.name == "lib":
                    break
    candidates.append(Path(sys.prefix) / "share" / package)
    for c in candidates:
        if (c / "msg").is_dir() or (c / "srv").is_dir():
            return c
    raise MessageDefinitionError(
        f"package {package!r}: no share/{package}/msg directory found "
        f"(looked in {', '.join(str(c) for c in candidates) or 'nowhere'})")


def _file(type_name: str, ext: str) -> Path:
    pkg, ns, name = split_type(type_name)
    path = share_dir(pkg) / ns / f"{name}{ext}"
    if not path.is_file():
        raise MessageDefinitionError(f"type {type_name!r}: {path} not found")
    return path


@functools.lru_cache(maxsize=None)
def msg_text(type_name: str) -> str:
    """The verbatim .msg file of one type."""
    return _file(type_name, ".msg").read_text(encoding="utf-8")


def dependencies(text: str, package: str) -> list:
    """Sorted nested type names ('pkg/Type') that the .msg text uses."""
    deps = set()
    for m in _FIELD_TYPE_RE.finditer(text):
        t = m.group(1)
        if t in PRIMITIVE_TYPES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full `ros2msg` schema text of a type, nested types included (see module doc)."""
    seen = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageDefinitionError(f"type {type_name!r}: nesting deeper than 50 levels")
        pkg, _, _ = split_type(name)
        text = msg_text(name)
        out = text
        for dep in dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += "\n" + SEPARATOR + "\nMSG: " + dep + "\n" + append(dep, depth - 1)
        return out

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> str:
    """'RIHS01_<sha256 hex>' of the type, as rosidl computed it."""
    full = normalize_type(type_name)
    path = _file(type_name, ".json")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise MessageDefinitionError(f"type {type_name!r}: cannot read {path}: {exc}") from None
    for entry in data.get("type_hashes", []):
        if entry.get("type_name") == full:
            return entry["hash_string"]
    raise MessageDefinitionError(f"type {type_name!r}: no type_hashes entry for {full} in {path}")
