"""Node parameters declared and validated from a spec table.

Each node lists its parameters once as :class:`Param` rows (name, default, unit, allowed range,
description); :func:`declare` declares them on the node (so ``--ros-args --params-file x.yaml``
and ``-p name:=value`` overrides apply), converts the values to the type of the default (a YAML
``1000`` is a valid ``1000.0``) and checks them. A value that is not allowed raises
:class:`ParameterError` whose message names the parameter, the value and what is allowed; the
node's ``main()`` prints it and exits with :data:`EXIT_BAD_PARAMETER`.

Overrides given for names that no row declares are reported too (a typo in a YAML file should
not pass silently): :func:`declare` raises for them unless ``allow_unknown`` — except names
that come only from a shared block of a parameter file (``/**:``, the block a launch file's
``parameters=[{...}]`` writes), which hold the session's common values for several nodes: those
are ignored with one warning. The same unknown name in the node's own block (``/**/probe_node:``)
or in a ``-p`` still stops the node.

A name the node does not have, set while it runs (``ros2 param set /probe_node max_forse_n 2``,
``ros2 param load``), is refused with the name, a close match and the node's parameters —
rclpy's own reason would be "Invalid access to undeclared parameter(s): []" (its check consumes
the generator it then prints).

While the node runs (:func:`live`), ``ros2 param set`` goes through the same rows: an allowed
value is applied, one that is not is refused with the same one-line reason and the old value
stays; a row with ``read_only`` (the reason it cannot change while the node runs) is declared
read-only, so rclpy refuses it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any, Callable, Sequence

EXIT_BAD_PARAMETER = 2

# Parameters every rclpy node has or that ROS tools set; never reported as unknown.
_ROS_OWN = {"use_sim_time", "start_type_description_service"}


class ParameterError(ValueError):
    """A parameter value that is not allowed; ``str()`` names parameter, value and allowed set."""

    def __init__(self, name: str, value: Any, allowed: str):
        self.name, self.value, self.allowed = name, value, allowed
        super().__init__(f"parameter '{name}' = {value!r}: allowed {allowed}")


@dataclass(frozen=True)
class Param:
    """One row of a node's parameter table.

    The type is that of ``default``: bool, int, float, str, or a list of float/int/str
    (``list_of`` names the element type of an empty default). ``low``/``high`` bound numbers and
    every element of numeric lists (``low_open``/``high_open`` make a bound strict); ``choices``
    restricts strings; ``length`` fixes a list's length; ``check`` is an extra predicate
    (value → error text or None) for rules a range cannot say.
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple[str, ...] | None = None
    length: int | None = None
    list_of: type | None = None
    check: Callable[[Any], str | None] | None = None
    read_only: str = ""          # why the value cannot change while the node runs ("" : live)

    @property
    def kind(self) -> type:
        return type(self.default)

    @property
    def element(self) -> type | None:
        if not isinstance(self.default, list):
            return None
        if self.list_of is not None:
            return self.list_of
        return type(self.default[0]) if self.default else str

    def allowed_text(self) -> str:
        """Human description of the allowed values, e.g. ``a number in (0, 20000] Hz``."""
        unit = f" {self.unit}" if self.unit else ""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.kind is bool:
            return "true or false"
        if self.kind is str:
            return "a string"
        rng = ""
        if self.low is not None and self.high is not None:
            rng = f" in {'(' if self.low_open else '['}{self.low:g}, {self.high:g}{')' if self.high_open else ']'}"
        elif self.low is not None:
            rng = f" {'>' if self.low_open else '≥'} {self.low:g}"
        elif self.high is not None:
            rng = f" {'<' if self.high_open else '≤'} {self.high:g}"
        if self.element is not None:
            n = f"{self.length} " if self.length is not None else ""
            what = "strings" if self.element is str else ("integers" if self.element is int else "numbers")
            return f"a list of {n}{what}{rng}{unit}".rstrip()
        what = "an integer" if self.kind is int else "a finite number"
        return f"{what}{rng}{unit}"

    # -------------------------------------------------------------- conversion + checks
    def _scalar(self, v: Any, kind: type) -> Any:
        bad = ParameterError(self.name, v, self.allowed_text())
        if kind is bool:
            if not isinstance(v, bool):
                raise bad
            return v
        if kind is str:
            if not isinstance(v, str):
                raise bad
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise bad
        if kind is int:
            if isinstance(v, float) and not v.is_integer():
                raise bad
            v = int(v)
        else:
            v = float(v)
            if not math.isfinite(v):
                raise bad
        if self.low is not None and (v < self.low or (self.low_open and v == self.low)):
            raise bad
        if self.high is not None and (v > self.high or (self.high_open and v == self.high)):
            raise bad
        return v

    def convert(self, v: Any) -> Any:
        """The validated value in the default's type; raises :class:`ParameterError`."""
        if self.element is not None:
            if v is None:               # rclpy reports an empty list override as None
                v = []
            if isinstance(v, (str, bytes)) or not isinstance(v, Sequence):
                raise ParameterError(self.name, v, self.allowed_text())
            try:
                out = [self._scalar(x, self.element) for x in v]
            except ParameterError:
                raise ParameterError(self.name, list(v), self.allowed_text()) from None
            if self.length is not None and len(out) != self.length:
                raise ParameterError(self.name, list(v), self.allowed_text())
        else:
            out = self._scalar(v, self.kind)
            if self.choices is not None and out not in self.choices:
                raise ParameterError(self.name, v, self.allowed_text())
        if self.check is not None:
            msg = self.check(out)
            if msg:
                raise ParameterError(self.name, v, msg)
        return out


def validate(specs: Sequence[Param], values: dict[str, Any]) -> SimpleNamespace:
    """Validated values (defaults for missing names) as attributes; no ROS needed."""
    return SimpleNamespace(**{p.name: p.convert(values.get(p.name, p.default)) for p in specs})


def _ros_args(argv: Sequence[str]) -> list[str]:
    """The tokens of ``argv`` inside ``--ros-args`` ... [``--``] sections."""
    out, inside = [], False
    for a in argv:
        if a == "--ros-args":
            inside = True
        elif a == "--" and inside:
            inside = False
        elif inside:
            out.append(a)
    return out


def _node_key_matches(key: str, fqn: str) -> bool:
    """Whether a parameter-file node key (``/**``, ``/**/probe_node``, ``/robot1/*``, a plain
    ``probe_node`` meaning ``/probe_node``) names the node ``fqn``, as rcl matches them:
    ``*`` is one name token, ``**`` any number of them."""
    pat = [t for t in key.strip("/").split("/") if t]
    name = [t for t in fqn.strip("/").split("/") if t]

    def match(i: int, j: int) -> bool:
        if i == len(pat):
            return j == len(name)
        if pat[i] == "**":
            return any(match(i + 1, k) for k in range(j, len(name) + 1))
        return j < len(name) and pat[i] in ("*", name[j]) and match(i + 1, j + 1)

    return match(0, 0)


def _flat(d: dict, prefix: str = "") -> set[str]:
    names = set()
    for k, v in d.items():
        if isinstance(v, dict):
            names |= _flat(v, f"{prefix}{k}.")
        else:
            names.add(f"{prefix}{k}")
    return names


def shared_only_names(argv: Sequence[str], fqn: str) -> set[str]:
    """Parameter names that reach node ``fqn`` only from shared blocks of its ``--params-file``
    files — blocks whose key ends in a wildcard (``/**:``, ``/robot1/*:``) rather than the
    node's name — and not from a block for this node or a ``-p`` on the command line. Such a
    name may belong to another node of the session; see :func:`declare`."""
    import yaml

    args = _ros_args(argv)
    files, given = [], set()
    for a, b in zip(args, args[1:] + [""]):
        if a == "--params-file":
            files.append(b)
        elif a in ("-p", "--param") and ":=" in b:
            given.add(b.split(":=", 1)[0].split(":")[-1])
    shared, own = set(), set()
    for path in files:
        try:
            with open(path) as fh:
                doc = yaml.safe_load(fh) or {}
        except (OSError, yaml.YAMLError):
            continue                      # rcl has read it already, or refused it
        for key, block in doc.items() if isinstance(doc, dict) else ():
            params = (block or {}).get("ros__parameters") if isinstance(block, dict) else None
            if not isinstance(params, dict) or not _node_key_matches(str(key), fqn):
                continue
            last = str(key).strip("/").split("/")[-1]
            (shared if last in ("*", "**") else own).update(_flat(params))
    return shared - own - given


def _close_hint(name: str, known: list[str]) -> str:
    import difflib

    close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def unknown_name_text(name: str, node_name: str, known) -> str:
    """'parameter 'x' is not a parameter of /n (did you mean 'y'?); its parameters: a, b, ...'."""
    known = sorted(set(known) - _ROS_OWN)
    return (f"parameter '{name}' is not a parameter of {node_name}{_close_hint(name, known)}; "
            f"its parameters: {', '.join(known)}")


def _declared_names_text(name: str, node_name: str, known) -> str:
    """The ``allowed`` part of a start-up ParameterError for an unknown name."""
    known = sorted(set(known) - _ROS_OWN)
    return f"a declared parameter name of {node_name}{_close_hint(name, known)}: {', '.join(known)}"


def _unknown_parameter_error(text: str):
    """An rclpy ParameterNotDeclaredException whose message is ``text``: rclpy's parameter
    service catches exactly that type and answers with ``str()`` of it as the reason."""
    from rclpy.exceptions import ParameterNotDeclaredException

    class UnknownParameter(ParameterNotDeclaredException):
        def __init__(self, message):
            Exception.__init__(self, message)

    return UnknownParameter(text)


def guard_unknown_names(node) -> None:
    """Refuse a set of an undeclared name on ``node`` with :func:`unknown_name_text` (one
    pre-set callback per node: :func:`live` adds its conversion to it rather than a second one,
    since rclpy concatenates the lists that pre-set callbacks return)."""
    if getattr(node, "_deform_pre_set", None) is not None:
        return
    hooks: list = []

    def pre_set(params):
        for prm in params:
            if not node.has_parameter(prm.name):
                raise _unknown_parameter_error(unknown_name_text(
                    prm.name, node.get_fully_qualified_name(), node._parameters.keys()))
        for hook in hooks:
            params = hook(params)
        return params

    node._deform_pre_set = hooks
    node.add_pre_set_parameters_callback(pre_set)


def reject_unknown_overrides(node, known, shared_ok: bool = True) -> None:
    """Raise :class:`ParameterError` for a start-up override (``-p``, a node block of a
    ``--params-file``) whose name is not in ``known``; names only from shared blocks (``/**:``)
    are ignored with one warning (see the module docstring)."""
    known = set(known) | _ROS_OWN
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    unknown = sorted(n for n in overrides if n not in known and not n.startswith("qos_overrides."))
    if not unknown:
        return
    import sys

    shared = shared_only_names(sys.argv, node.get_fully_qualified_name()) if shared_ok else set()
    stop = [n for n in unknown if n not in shared]
    if stop:
        raise ParameterError(stop[0], overrides[stop[0]].value, _declared_names_text(
            stop[0], node.get_fully_qualified_name(), known))
    node.get_logger().warning(
        f"ignoring {', '.join(unknown)}: from a shared block ('/**:') of a parameter file, and not "
        f"a parameter of {node.get_name()}")


def declare(node, specs: Sequence[Param], allow_unknown: bool = False) -> SimpleNamespace:
    """Declare every row on ``node`` and return the validated values as attributes.

    Raises :class:`ParameterError` for the first value that is not allowed, and for an override
    whose name no row declares (unless ``allow_unknown``).
    """
    from rcl_interfaces.msg import ParameterDescriptor

    values = {}
    for p in specs:
        text = f"{p.description} [{p.allowed_text()}]"
        if p.read_only:
            text += f" [read-only: {p.read_only}]"
        desc = ParameterDescriptor(description=text, dynamic_typing=True, read_only=bool(p.read_only))
        values[p.name] = node.declare_parameter(p.name, p.default, desc).value
    if not allow_unknown:
        reject_unknown_overrides(node, {p.name for p in specs})
        guard_unknown_names(node)
    return validate(specs, values)


def live(node, specs: Sequence[Param], apply: Callable[[SimpleNamespace, dict[str, Any]], None],
         check: Callable[[SimpleNamespace], None] | None = None) -> None:
    """Make the parameters of ``specs`` live on ``node`` (after :func:`declare`).

    ``ros2 param set`` (any SetParameters request) then goes through the start-up rules: each
    value is converted and checked by its row (:meth:`Param.convert`), then ``check(values)``
    applies the rules that join several parameters. A value that is not allowed is refused —
    ``SetParametersResult(successful=False, reason=<the ParameterError's one line>)`` — and the
    old value stays. An allowed one is handed to ``apply(values, changes)`` (the full new values
    and the changed ones), which puts it into effect (it may raise ParameterError too, which
    refuses the change); ``node.p`` then becomes the new values. Rows with ``read_only`` were
    declared read-only: rclpy refuses them before this callback (their description says why).
    Integers given for a float parameter are stored as floats (``ros2 param set x 1`` → 1.0).
    """
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter

    rows = {p.name: p for p in specs}

    def as_declared(params):
        out = []
        for prm in params:
            row = rows.get(prm.name)
            v = prm.value
            if row is not None and row.kind is float and isinstance(v, int) and not isinstance(v, bool):
                prm = Parameter(prm.name, Parameter.Type.DOUBLE, float(v))
            elif (row is not None and row.element is float and isinstance(v, (list, tuple)) and v
                  and all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
                prm = Parameter(prm.name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in v])
            out.append(prm)
        return out

    def on_set(params):
        changes = {}
        try:
            for prm in params:
                row = rows.get(prm.name)
                if row is not None:
                    changes[prm.name] = row.convert(prm.value)
            if not changes:
                return SetParametersResult(successful=True)
            new = SimpleNamespace(**{**vars(node.p), **changes})
            if check is not None:
                check(new)
            apply(new, changes)
        except ParameterError as e:
            _keep_declared_types(node, [prm.name for prm in params if prm.name in rows])
            return SetParametersResult(successful=False, reason=str(e))
        node.p = new
        node.get_logger().info("parameters set: " + ", ".join(f"{k} = {v!r}" for k, v in changes.items()))
        return SetParametersResult(successful=True)

    guard_unknown_names(node)                   # the one pre-set callback; conversion runs in it
    node._deform_pre_set.append(as_declared)
    node.add_on_set_parameters_callback(on_set)


def _keep_declared_types(node, names) -> None:
    """rclpy writes a refused value's type into a dynamically typed descriptor before asking the
    callbacks; put back the type of the value that stays."""
    for name in names:
        node.describe_parameter(name).type = node.get_parameter(name).type_.value


def describe(specs: Sequence[Param]) -> str:
    """Markdown table of a spec table (docs/nodes.md is written from it)."""
    rows = ["| parameter | default | allowed | meaning | at runtime |", "|---|---|---|---|---|"]
    for p in specs:
        live = f"read-only: {p.read_only}" if p.read_only else "live"
        rows.append(f"| `{p.name}` | `{p.default!r}` | {p.allowed_text()} | {p.description} | {live} |")
    return "\n".join(rows)
