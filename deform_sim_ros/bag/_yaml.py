"""A tiny YAML emitter that writes what yaml-cpp's `YAML::Dump` writes for block nodes.

rosbag2 writes metadata.yaml (and the QoS strings in MCAP channel metadata) with yaml-cpp:
block style, two-space indentation, block sequences indented under their key, `~` for null,
`""` for the empty string, `[]`/`{}` for empty collections, no trailing newline. PyYAML's
default style differs (sequences not indented), so we emit by hand; reading uses PyYAML.
"""
import re

_PLAIN_OK = re.compile(r"^[A-Za-z0-9_/.][A-Za-z0-9_/.:\- ]*$")
_RESERVED = {
    "~", "null", "Null", "NULL", "true", "True", "TRUE", "false", "False", "FALSE",
    "yes", "Yes", "YES", "no", "No", "NO", "on", "On", "ON", "off", "Off", "OFF", "y", "Y", "n", "N",
}


def scalar(value) -> str:
    """One scalar as yaml-cpp writes it (bool, int, float, None or str)."""
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if not isinstance(value, str):
        raise TypeError(f"cannot emit {type(value).__name__} as a YAML scalar: {value!r}")
    if value == "":
        return '""'
    if (_PLAIN_OK.match(value) and value not in _RESERVED and not value.endswith(" ")
            and ": " not in value and not value.endswith(":")):
        return value
    escaped = value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n").replace("\t", "\\t")
    return f'"{escaped}"'


def _is_block(value) -> bool:
    return isinstance(value, (dict, list)) and len(value) > 0


def _inline(value) -> str:
    if isinstance(value, dict):
        return "{}"
    if isinstance(value, list):
        return "[]"
    return scalar(value)


def _block(value, indent: int) -> list:
    pad = " " * indent
    lines = []
    if isinstance(value, dict):
        for key, item in value.items():
            if _is_block(item):
                lines.append(f"{pad}{scalar(str(key))}:")
                lines.extend(_block(item, indent + 2))
            else:
                lines.append(f"{pad}{scalar(str(key))}: {_inline(item)}")
    else:
        for item in value:
            if _is_block(item):
                sub = _block(item, indent + 2)
                sub[0] = f"{pad}- {sub[0][indent + 2:]}"
                lines.extend(sub)
            else:
                lines.append(f"{pad}- {_inline(item)}")
    return lines


def dump(value) -> str:
    """The document for `value` (dict, list or scalar), without a trailing newline."""
    if not _is_block(value):
        return _inline(value)
    return "\n".join(_block(value, 0))
