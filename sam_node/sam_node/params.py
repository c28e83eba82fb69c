"""The nodes' parameters: declared from a :class:`ParamSpec`, read back coerced and checked.

One spec per parameter (name, default, kind, description, unit, accepted range, read-only). A
:class:`ParamTable` declares them with a full ``ParameterDescriptor`` (the description with its
unit, the numeric range, ``read_only`` for what is fixed at start-up) and ``dynamic_typing``, so
that ``-p amplitude_m:=1`` (an integer literal for a float parameter) is taken as 1.0 instead of
failing inside rclpy with a type error that does not say what the valid range is; :meth:`values`
coerces each value to its kind and checks its range. Every refusal is one
:class:`ParameterError` naming the parameter, its value and what is accepted.
:func:`install_param_validation` runs the same checks on every set-parameters call.

Every node follows one pattern: ``table = ParamTable(node, specs, NodeError)``; at start-up
``settings = build(table.values())``; then ``install_param_validation(node, table, build, apply)``,
so that a change at run time passes the same ``build`` as the start-up values and is applied whole
(``apply(settings, changed)``) or refused with one line naming the parameter. Parameters fixed at start-up are ``read_only``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from rclpy.exceptions import ParameterException

#: the kinds a :class:`ParamSpec` knows
KINDS = ('float', 'int', 'bool', 'str', 'vec3', 'float_array', 'int_array', 'str_array')


class ParameterError(ParameterException, ValueError):
    """A parameter's value is not accepted; names the parameter, the value and what is valid.

    An rclpy ``ParameterException`` (as rclpy's own refusals are) and a ``ValueError``.
    """

    def __init__(self, name: str, value: object, valid: str) -> None:
        self.name, self.value, self.valid = name, value, valid
        ValueError.__init__(self, f'parameter {name!r} = {value!r} is invalid: expected {valid}')


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: ``kind`` one of :data:`KINDS`; ``range`` (lo, hi), inclusive, for numbers
    (each element of a numeric array); arrays read back as lists, ``vec3`` as a tuple; ``read_only``: fixed at start-up
    (rclpy refuses a change before any callback); ``finite=False``: a float may be NaN or infinite (a value
    with a meaning of its own, checked by the node). A ``default`` of None declares the parameter unset (its
    value is None until given)."""

    name: str
    default: Any
    kind: str
    description: str
    unit: str = ''
    range: tuple[float, float] | None = None
    read_only: bool = False
    finite: bool = True

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            msg = f'parameter {self.name!r}: unknown kind {self.kind!r}'
            raise AssertionError(msg)

    @property
    def text(self) -> str:
        """The description, with the unit in brackets unless it says it already."""
        if self.unit and f'[{self.unit}]' not in self.description:
            return f'{self.description} [{self.unit}]'
        return self.description

    def range_text(self) -> str:
        lo, hi = self.range  # type: ignore[misc]
        return f'[{lo:g}, {hi:g}]' + (f' {self.unit}' if self.unit else '')


def descriptor(spec: ParamSpec) -> Any:
    """The ``ParameterDescriptor`` of ``spec``."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    d = ParameterDescriptor(description=spec.text, read_only=spec.read_only, dynamic_typing=True)
    if spec.range is not None:
        lo, hi = spec.range
        if spec.kind in ('int', 'int_array'):
            d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


_UNSET = {'float_array': 'DOUBLE_ARRAY', 'int_array': 'INTEGER_ARRAY', 'str_array': 'STRING_ARRAY',
          'vec3': 'DOUBLE_ARRAY', 'float': 'DOUBLE', 'int': 'INTEGER', 'bool': 'BOOL', 'str': 'STRING'}


def declare(node: Any, spec: ParamSpec, error: type[ParameterError] = ParameterError) -> None:
    """Declare ``spec`` on ``node``; a given value out of its range raises ``error``."""
    from rclpy.exceptions import InvalidParameterValueException
    from rclpy.parameter import Parameter

    d = descriptor(spec)
    default: Any = spec.default
    if default is None:  # unset: rclpy takes its type, not dynamic typing
        default, d.dynamic_typing = getattr(Parameter.Type, _UNSET[spec.kind]), False
    try:
        node.declare_parameter(spec.name, default, d)
    except InvalidParameterValueException as exc:
        given = getattr(node, '_parameter_overrides', {}).get(spec.name)  # rclpy keeps no value in the exception
        value = spec.default if given is None else given.value
        raise error(spec.name, value, spec.range_text() if spec.range is not None else str(exc)) from None


def coerce(spec: ParamSpec, raw: Any, error: type[ParameterError] = ParameterError) -> Any:
    """``raw`` as ``spec.kind`` within ``spec.range``, or ``error`` naming the parameter."""
    k, name = spec.kind, spec.name
    if raw is None and spec.default is None:
        return None  # unset
    if k == 'float':
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or (spec.finite and not math.isfinite(raw)):
            raise error(name, raw, f'a {"finite " if spec.finite else ""}number ({spec.description})')
        return float(raw) if not math.isfinite(raw) else _in_range(spec, float(raw), error)
    if k == 'int':
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise error(name, raw, f'an integer ({spec.description})')
        return _in_range(spec, int(raw), error)
    if k == 'bool':
        if not isinstance(raw, bool):
            raise error(name, raw, 'true or false')
        return raw
    if k == 'str':
        if not isinstance(raw, str):
            raise error(name, raw, 'a string')
        return raw
    if k == 'vec3':
        try:
            v = [float(x) for x in raw]
        except (TypeError, ValueError):
            raise error(name, raw, f'three numbers ({spec.description})') from None
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            raise error(name, list(v), f'three finite numbers ({spec.description})')
        return tuple(_in_range(spec, x, error, whole=v) for x in v)
    if k == 'str_array':
        if isinstance(raw, str) or not all(isinstance(x, str) for x in raw):
            raise error(name, raw, 'a list of strings')
        return list(raw)
    if k == 'int_array':
        if isinstance(raw, str) or not all(isinstance(x, int) and not isinstance(x, bool) for x in raw):
            raise error(name, list(raw) if not isinstance(raw, str) else raw, f'a list of integers ({spec.description})')
        return [_in_range(spec, int(x), error, whole=list(raw)) for x in raw]
    # float_array
    try:
        v = [float(x) for x in raw if not isinstance(x, bool)]
    except (TypeError, ValueError):
        raise error(name, raw, f'a list of numbers ({spec.description})') from None
    if isinstance(raw, str) or len(v) != len(raw) or (spec.finite and not all(math.isfinite(x) for x in v)):
        raise error(name, raw if isinstance(raw, str) else list(raw),
                    f'a list of {"finite " if spec.finite else ""}numbers ({spec.description})')
    return [_in_range(spec, x, error, whole=v) if math.isfinite(x) else x for x in v]


def _in_range(spec: ParamSpec, v: Any, error: type[ParameterError], whole: Any = None) -> Any:
    if spec.range is not None and not spec.range[0] <= v <= spec.range[1]:
        raise error(spec.name, v if whole is None else whole, spec.range_text())
    return v


class ParamTable:
    """Declares a node's parameters (:func:`declare`) and reads them back (:func:`coerce`).

    ``error`` is the node's own :class:`ParameterError` subclass, raised for every refusal.
    """

    def __init__(self, node: Any, specs: Sequence[ParamSpec], error: type[ParameterError] = ParameterError) -> None:
        self.node = node
        self.error = error
        self.specs = {s.name: s for s in specs}
        for s in specs:
            declare(node, s, error)

    def values(self, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """Current values (with ``overrides`` applied: the proposal of a set-parameters call)."""
        from rclpy.exceptions import ParameterUninitializedException

        out = {}
        for name, spec in self.specs.items():
            if overrides and name in overrides:
                raw = overrides[name]
            else:
                try:
                    raw = self.node.get_parameter(name).value
                except ParameterUninitializedException:
                    raw = None
            out[name] = coerce(spec, raw, self.error)
        return out


def install_param_validation(node: Any, table: ParamTable, build: Callable[[dict[str, Any]], Any],
                             apply: Callable[[Any, frozenset[str]], None] | None, *, fixed_reason: str = '',
                             errors: tuple[type[BaseException], ...] = ()) -> None:
    """Validate every set-parameters call with ``build``; apply the result or refuse with the reason.

    ``build`` gets every parameter of the table (the call's values in place of the current ones);
    ``apply(result, changed)`` also gets the names the call set (a parameter that is a request,
    such as a fault to inject, acts only when set). ``apply=None`` makes the node's own parameters read-only after start-up (``fixed_reason``
    says why); ``use_sim_time`` and foreign parameters are left to rclpy. ``build`` raising a
    :class:`ParameterError`, the table's error or one of ``errors`` refuses the call with its message.
    """
    from rcl_interfaces.msg import SetParametersResult

    def on_set(params: list[Any]) -> Any:
        ours = {p.name: p.value for p in params if p.name in table.specs}
        if not ours:
            return SetParametersResult(successful=True)
        if apply is None:
            return SetParametersResult(successful=False, reason=fixed_reason)
        try:
            result = build(table.values(ours))
        except (ParameterError, table.error, *errors) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        apply(result, frozenset(ours))
        node.get_logger().info(f'parameters updated: {ours}')
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
