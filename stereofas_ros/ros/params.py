"""Parameter declarations with descriptors, and the checks of live updates.

Each node lists its parameters once as :class:`Param` specs; :func:`declare` declares them with
a ``ParameterDescriptor`` (description, range, read_only) and :func:`check_update` is the body
of the node's set-parameters callback (rclpy already enforces ranges, types and read_only; the
choices and custom checks are ours).

Values as ROS users type them: ``-p fps:=30`` and ``ros2 param set fps 25`` give an integer
where a double is declared; :func:`declare` accepts it (as a double) at start-up and live. A
bad value at start-up (wrong type, out of range, not one of the choices, failing its check)
raises :class:`~stereofas_ros.errors.ConfigError` with one "expected X, got Y" line, which
``run_node`` logs before it exits with code 2; only a spec with ``keep_bad`` keeps the value
and logs it (the recorder's session metadata: a session cannot start until it is fixed).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

from stereofas_ros.contract import MAX_IMAGE_SIZE
from stereofas_ros.errors import ConfigError

TYPE_NAMES = {
    Parameter.Type.BOOL: 'a boolean', Parameter.Type.INTEGER: 'an integer',
    Parameter.Type.DOUBLE: 'a double', Parameter.Type.STRING: 'a string',
    Parameter.Type.BYTE_ARRAY: 'a byte array', Parameter.Type.BOOL_ARRAY: 'a list of booleans',
    Parameter.Type.INTEGER_ARRAY: 'a list of integers',
    Parameter.Type.DOUBLE_ARRAY: 'a list of doubles',
    Parameter.Type.STRING_ARRAY: 'a list of strings',
}


def _type_of(value: Any) -> Parameter.Type | None:
    try:
        return Parameter.Type.from_parameter_value(value)
    except TypeError:
        return None


@dataclass(frozen=True)
class Param:
    """One parameter: name (dotted), default, description, and what values it accepts."""

    name: str
    default: Any
    description: str
    read_only: bool = False
    range: tuple[float, float] | None = None
    choices: Sequence[str] | None = None
    check: Callable[[Any], str | None] | None = None  # returns a reason to reject, or None
    keep_bad: bool = False  # a bad value at start-up is logged and kept (else: an error)

    @property
    def type(self) -> Parameter.Type:
        """The declared type (the default's)."""
        kind = _type_of(self.default)
        if kind is None:
            raise ConfigError(f'{self.name}: expected a parameter default, got'
                              f' {self.default!r}')
        return kind

    def as_type(self, value: Any) -> Any:
        """``value`` as the declared type: an integer (list) where a double (list) is declared
        becomes a double (list). Raises ConfigError for another type."""
        declared, given = self.type, _type_of(value)
        if declared == Parameter.Type.DOUBLE and given == Parameter.Type.INTEGER:
            return float(value)
        if declared == Parameter.Type.DOUBLE_ARRAY and given == Parameter.Type.INTEGER_ARRAY:
            return [float(v) for v in value]
        if given != declared:
            kind = TYPE_NAMES.get(given, 'no value') if given is not None else 'no value'
            raise ConfigError(f'{self.name}: expected {TYPE_NAMES[declared]}, got {value!r}'
                              f' ({kind})')
        return value

    def coerce(self, value: Any) -> Any:
        """:meth:`as_type`, then the range: raises ConfigError for a value out of range."""
        value = self.as_type(value)
        if self.range is not None and self.type in (Parameter.Type.INTEGER,
                                                    Parameter.Type.DOUBLE):
            lo, hi = self.range
            if not lo <= value <= hi:
                raise ConfigError(f'{self.name}: expected a value in [{lo}, {hi}], got'
                                  f' {value!r}')
        return value

    def descriptor(self) -> ParameterDescriptor:
        desc = self.description
        if self.choices:
            desc += f' (one of: {", ".join(self.choices)})'
        d = ParameterDescriptor(description=desc, read_only=self.read_only)
        if self.range is not None:
            lo, hi = self.range
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
            elif isinstance(self.default, float):
                d.floating_point_range = [FloatingPointRange(from_value=float(lo),
                                                             to_value=float(hi), step=0.0)]
        return d

    def reason_to_reject(self, value: Any) -> str | None:
        if self.choices is not None and value not in self.choices:
            return f'{self.name}: expected one of {list(self.choices)}, got {value!r}'
        if self.check is not None:
            reason = self.check(value)
            if reason:
                return f'{self.name}: {reason}'
        return None


def declare(node: Node, specs: Iterable[Param]) -> dict[str, Any]:
    """Declare every spec; returns {name: value} after overrides, each value checked.

    Raises ConfigError (one line, "expected X, got Y") for a bad value at start-up, except for
    specs with ``keep_bad``. Also registers the node's pre-set callback that turns a live
    integer for a declared double into a double."""
    specs = list(specs)
    values: dict[str, Any] = {}
    for p in specs:
        value = _declare_one(node, p)
        reason = p.reason_to_reject(value)
        if reason and not p.keep_bad:
            raise ConfigError(reason)
        if reason:
            node.get_logger().error(f'{reason} (kept: set it before it is used)')
        values[p.name] = value
    doubles = {p.name: p for p in specs
               if p.type in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY)}

    def as_declared(params: list[Parameter]) -> list[Parameter]:
        return [_as_double(doubles[prm.name], prm) if prm.name in doubles else prm
                for prm in params]

    node.add_pre_set_parameters_callback(as_declared)
    return values


def _declare_one(node: Node, p: Param) -> Any:
    """Declare one spec; an override of the wrong type or out of range is read back, coerced
    (integer -> double) or refused with a ConfigError, then declared as coerced."""
    try:
        return node.declare_parameter(p.name, p.default, p.descriptor()).value
    except (InvalidParameterTypeException, InvalidParameterValueException):
        pass  # nothing was declared: read what was given, without a type, then retry
    given = node.declare_parameter(p.name, p.default,
                                   ParameterDescriptor(dynamic_typing=True)).value
    node.undeclare_parameter(p.name)
    value = p.coerce(given)
    try:
        return node.declare_parameter(p.name, value, p.descriptor(), ignore_override=True).value
    except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
        raise ConfigError(f'{p.name}: expected a valid value, got {given!r} ({exc})') from exc


def _as_double(spec: Param, prm: Parameter) -> Parameter:
    """A live integer (list) for a declared double (list) as a double (list); else as is."""
    if prm.type_ in (Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
        return Parameter(prm.name, spec.type, spec.as_type(prm.value))
    return prm


def check_update(specs: dict[str, Param], params: list[Parameter]) -> SetParametersResult:
    """Reject a live update (all of it) if any value fails its spec's checks."""
    for prm in params:
        spec = specs.get(prm.name)
        if spec is None:
            continue
        reason = spec.reason_to_reject(prm.value)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
    return SetParametersResult(successful=True)


RELIABILITY = ('reliable', 'best_effort')


def qos_params(prefix: str, reliability: str, depth: int = 5) -> list[Param]:
    """The QoS parameters of a publisher / subscriber group (REP 2003 defaults)."""
    return [
        Param(f'{prefix}.reliability', reliability, f'{prefix} QoS reliability',
              read_only=True, choices=RELIABILITY),
        Param(f'{prefix}.depth', depth, f'{prefix} QoS history depth', read_only=True,
              range=(1, 1000)),
    ]


def max_image_size_param() -> Param:
    """``max_image_size``: the bound on the width and height of every image and camera_info a
    node takes (checked before anything of that size is allocated)."""
    return Param('max_image_size', MAX_IMAGE_SIZE, 'largest width and height (px) of an image'
                 ' or camera_info taken; larger ones are refused', read_only=True,
                 range=(16, 65536))


def make_qos(reliability: str, depth: int) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=int(depth),
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT),
    )
