"""Node parameters declared once: the :class:`ParamSpec` table and what is made from it.

Every node describes its parameters once, in a table of :class:`ParamSpec`. From that
table

* :func:`settings_from` makes the node's frozen settings dataclass (one field per
  parameter, its default from the table: no default is written twice),
* :class:`ParameterBinding` declares each parameter with a ``ParameterDescriptor``
  (description, integer or floating-point range, allowed choices, read-only flag),
  validates the start-up values and raises :class:`ParameterError` (a ``ValueError``)
  naming every bad parameter and the accepted values, before the node creates any
  publisher or subscription, reads the values into the settings object, and rejects bad
  ``ros2 param set`` calls with the same messages, then hands the node a fresh settings
  object through ``on_change``;
* a spec with ``table=`` takes its constraint from a :mod:`gmmkvs_ros.learning.params`
  table, so the learner's parameters accept exactly what the estimator and the CLI do.
"""
from __future__ import annotations

import dataclasses
import math
import sys
import threading
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from gmmkvs_ros.errors import RosError
from gmmkvs_ros.learning.params import check_param, describe, parse_text

__all__ = [
    "ParamSpec",
    "ParameterError",
    "ParameterBinding",
    "settings_from",
    "check_settings",
    "positive",
    "MAX_STRING_LENGTH",
    "MAX_LIST_LENGTH",
]

S = TypeVar("S")

_KINDS: dict[str, tuple[int, Parameter.Type]] = {
    "bool": (ParameterType.PARAMETER_BOOL, Parameter.Type.BOOL),
    "int": (ParameterType.PARAMETER_INTEGER, Parameter.Type.INTEGER),
    "float": (ParameterType.PARAMETER_DOUBLE, Parameter.Type.DOUBLE),
    "str": (ParameterType.PARAMETER_STRING, Parameter.Type.STRING),
    "float_list": (ParameterType.PARAMETER_DOUBLE_ARRAY, Parameter.Type.DOUBLE_ARRAY),
    "int_list": (ParameterType.PARAMETER_INTEGER_ARRAY, Parameter.Type.INTEGER_ARRAY),
    "str_list": (ParameterType.PARAMETER_STRING_ARRAY, Parameter.Type.STRING_ARRAY),
    "bool_list": (ParameterType.PARAMETER_BOOL_ARRAY, Parameter.Type.BOOL_ARRAY),
}


#: Longest string value (and list) a parameter accepts: PATH_MAX on Linux. Longer text is no
#: topic, name or path any node can use, only a way to make a node fail later.
MAX_STRING_LENGTH = 4096
MAX_LIST_LENGTH = 4096


class ParameterError(RosError, ValueError):
    """A node parameter has a value the node cannot work with.

    The message names each offending parameter, the value given and what is accepted,
    so the user can fix the params file or the ``-p name:=value`` override.
    """


@dataclass(frozen=True)
class ParamSpec:
    """One node parameter: name, default, documentation and constraints.

    Parameters
    ----------
    name : str
        Parameter name (also the field name of the node's settings dataclass).
    default : Any
        Default value; its Python type fixes the ROS parameter type unless ``kind``
        is given (required for empty-list defaults).
    description : str
        Shown by ``ros2 param describe``.
    kind : str, optional
        One of ``bool, int, float, str, float_list, int_list, str_list, bool_list``.
    min, max : float, optional
        Inclusive bounds, published as IntegerRange / FloatingPointRange (scalars) or
        checked per element (lists).
    choices : sequence of str, optional
        Allowed values of a string parameter.
    length : int, optional
        Required length of a list parameter.
    read_only : bool
        Only settable at start-up (topic names, QoS, paths opened once).
    check : callable, optional
        ``check(value) -> str | None``; a returned string is the reason the value is
        rejected (for constraints ranges cannot express, e.g. strictly positive).
    table : mapping, optional
        A :mod:`gmmkvs_ros.learning.params` constraint table holding ``name`` (e.g.
        ``TRAJECTORY_MODEL_CONSTRAINTS``): the value (text parsed as the CLI parses it)
        is checked against it with its error text, and its interval is the advertised
        range text (``additional_constraints``). Give no ``min``/``max`` then: the table is
        the one declaration.
    """

    name: str
    default: Any
    description: str
    kind: str | None = None
    min: float | None = None
    max: float | None = None
    choices: Sequence[str] | None = None
    length: int | None = None
    read_only: bool = False
    check: Callable[[Any], str | None] | None = None
    table: Mapping[str, Sequence[Any]] | None = None

    def __post_init__(self) -> None:
        if self.table is not None and (self.min is not None or self.max is not None):
            raise ValueError(f"parameter {self.name!r}: bounds come from its table; drop min/max")

    def resolved_kind(self) -> str:
        """The parameter's kind (explicit, or inferred from the default)."""
        if self.kind is not None:
            if self.kind not in _KINDS:
                raise ValueError(
                    f"parameter {self.name!r}: unknown kind {self.kind!r}; use one of {sorted(_KINDS)}"
                )
            return self.kind
        d = self.default
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "int"
        if isinstance(d, float):
            return "float"
        if isinstance(d, str):
            return "str"
        if isinstance(d, (list, tuple)) and d:
            first = d[0]
            if isinstance(first, bool):
                return "bool_list"
            if isinstance(first, int):
                return "int_list"
            if isinstance(first, float):
                return "float_list"
            if isinstance(first, str):
                return "str_list"
        raise ValueError(f"parameter {self.name!r}: give kind= for default {d!r}")

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` advertised for this parameter."""
        kind = self.resolved_kind()
        desc = ParameterDescriptor(
            name=self.name,
            type=_KINDS[kind][0],
            description=self.description,
            read_only=self.read_only,
        )
        notes = []
        vmin, vmax = self.min, self.max
        if kind == "int" and (vmin is not None or vmax is not None):
            lo = int(vmin) if vmin is not None else -(2**63)
            hi = int(vmax) if vmax is not None else 2**63 - 1
            desc.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        elif kind == "float" and (vmin is not None or vmax is not None):
            lo = float(vmin) if vmin is not None else -sys.float_info.max
            hi = float(vmax) if vmax is not None else sys.float_info.max
            desc.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
        elif kind.endswith("_list") and (vmin is not None or vmax is not None):
            notes.append(f"each element in [{vmin}, {vmax}]")
        if self.table is not None:
            # The accepted values as text, no integer/floating_point_range: rclpy would
            # reject an out-of-range set with its own message before the table's check,
            # and the estimator, the CLI and the node must say the same thing.
            notes.append(describe(self.table[self.name]))
        if self.choices:
            notes.append("one of: " + ", ".join(self.choices))
        if self.length is not None:
            notes.append(f"exactly {self.length} elements")
        desc.additional_constraints = "; ".join(notes)
        return desc

    def validate(self, value: Any) -> str | None:
        """Return why ``value`` is not acceptable, or None if it is."""
        kind = self.resolved_kind()
        if kind == "str" and not isinstance(value, str):
            return f"{self.name}={value!r} must be text"
        texts = [value] if kind == "str" else (list(value) if kind == "str_list" else [])
        for i, text in enumerate(texts):
            where = self.name if kind == "str" else f"{self.name}[{i}]"
            if "\x00" in text:
                return f"{where} contains a NUL character; no topic, name or path can hold one"
            if len(text) > MAX_STRING_LENGTH:
                return (f"{where} is {len(text)} characters long; at most "
                        f"{MAX_STRING_LENGTH} are accepted")
        if kind.endswith("_list") and len(value) > MAX_LIST_LENGTH:
            return f"{self.name} has {len(value)} elements; at most {MAX_LIST_LENGTH} are accepted"
        if kind in ("int", "float"):
            if kind == "float" and self.table is None and not math.isfinite(value):
                return f"{self.name}={value!r} is not a finite number"
            if self.min is not None and value < self.min:
                return f"{self.name}={value!r} is below the minimum {self.min}"
            if self.max is not None and value > self.max:
                return f"{self.name}={value!r} is above the maximum {self.max}"
        if kind.endswith("_list"):
            if self.length is not None and len(value) != self.length:
                return f"{self.name} has {len(value)} elements; give exactly {self.length}"
            for i, v in enumerate(value):
                if kind == "float_list" and not math.isfinite(v):
                    return f"{self.name}[{i}]={v!r} is not a finite number"
                if self.min is not None and v < self.min:
                    return f"{self.name}[{i}]={v!r} is below the minimum {self.min}"
                if self.max is not None and v > self.max:
                    return f"{self.name}[{i}]={v!r} is above the maximum {self.max}"
        if self.choices is not None and value not in self.choices:
            return f"{self.name}={value!r} is not allowed; use one of: {', '.join(self.choices)}"
        if self.table is not None:
            parsed = parse_text(self.table, self.name, value) if kind == "str" else value
            reason = check_param(self.table, self.name, parsed)
            if reason:
                return reason
        if self.check is not None:
            return self.check(value)
        return None


#: Python type of each kind's value in a settings object (lists become tuples: frozen).
_PY_TYPES: dict[str, Any] = {
    "bool": bool, "int": int, "float": float, "str": str,
    "float_list": tuple[float, ...], "int_list": tuple[int, ...],
    "str_list": tuple[str, ...], "bool_list": tuple[bool, ...],
}


def settings_from(specs: Iterable[ParamSpec]) -> Callable[[type[S]], type[S]]:
    """Class decorator: a frozen dataclass with one field per :class:`ParamSpec` of ``specs``.

    Each field has the parameter's name, its kind's Python type and its default (lists
    as tuples), so a node's settings class repeats nothing of its parameter table; the
    decorated class body holds only docstring, properties and methods.

    Parameters
    ----------
    specs : iterable of ParamSpec
        The node's parameter table (its order is the fields' order).

    Returns
    -------
    callable
        ``decorator(cls) -> cls`` turned into ``dataclass(frozen=True)``; the table is kept
        as ``cls.PARAM_SPECS``.
    """
    table = tuple(specs)

    def decorate(cls: type[S]) -> type[S]:
        own = dict(cls.__dict__.get("__annotations__", {}))
        clash = [s.name for s in table if s.name in own or s.name in cls.__dict__]
        if clash:
            raise TypeError(f"{cls.__name__} defines {clash} itself; they come from the ParamSpec table")
        annotations = {}
        for spec in table:
            annotations[spec.name] = _PY_TYPES[spec.resolved_kind()]
            default = spec.default
            setattr(cls, spec.name, tuple(default) if isinstance(default, list) else default)
        cls.__annotations__ = {**annotations, **own}
        cls.PARAM_SPECS = table  # type: ignore[attr-defined]
        return dataclass(frozen=True)(cls)

    return decorate


def check_settings(settings: Any) -> list[str]:
    """Why each field of a :func:`settings_from` object is unacceptable (empty: all fine).

    For settings built without a node (tests, the ROS-free training path): the same
    per-parameter checks and texts as ``ros2 param set`` gets.
    """
    problems = []
    for spec in type(settings).PARAM_SPECS:
        value = getattr(settings, spec.name)
        if spec.resolved_kind().endswith("_list"):
            value = list(value)
        reason = spec.validate(value)
        if reason:
            problems.append(reason)
    return problems


def positive(name: str) -> Callable[[Any], str | None]:
    """A ``ParamSpec.check`` accepting only values strictly greater than zero."""

    def _check(value: Any) -> str | None:
        return None if value > 0 else f"{name}={value!r} must be greater than 0"

    return _check


def _as_python(kind: str, value: Any) -> Any:
    if value is None:
        return [] if kind.endswith("_list") else None
    if kind.endswith("_list"):
        return list(value)
    return value


class ParameterBinding:
    """Declare, validate and keep the parameters of a node in a frozen settings object.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the parameters.
    specs : iterable of ParamSpec
        The node's parameter table.
    settings_cls : type
        Frozen dataclass whose fields are (a subset of, or all) the parameter names.
    cross_check : callable, optional
        ``cross_check(values: dict) -> str | None`` for constraints between parameters.
    on_change : callable, optional
        Called with the new settings object after an accepted runtime change.

    Raises
    ------
    ParameterError
        A start-up value is out of range, of the wrong type or rejected by a check.
    """

    def __init__(
        self,
        node: Node,
        specs: Iterable[ParamSpec],
        settings_cls: type[S],
        *,
        cross_check: Callable[[Mapping[str, Any]], str | None] | None = None,
        on_change: Callable[[S], None] | None = None,
    ) -> None:
        self._node = node
        self.specs: dict[str, ParamSpec] = {s.name: s for s in specs}
        self._cls = settings_cls
        self._cross_check = cross_check
        self._on_change = on_change
        self._lock = threading.Lock()
        values, problems = self._declare_all()
        problems += [p for p in (spec.validate(values[n]) for n, spec in self.specs.items()
                                 if n in values) if p]
        if not problems and cross_check is not None:
            extra = cross_check(values)
            if extra:
                problems.append(extra)
        if problems:
            raise ParameterError(_format_problems(node.get_name(), problems))
        self._values = values
        self.settings: S = self._build(values)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._after_set)

    def _declare_all(self) -> tuple[dict[str, Any], list[str]]:
        values: dict[str, Any] = {}
        problems: list[str] = []
        for name, spec in self.specs.items():
            kind = spec.resolved_kind()
            default = spec.default
            if isinstance(default, tuple):
                default = list(default)
            initial = _KINDS[kind][1] if (kind.endswith("_list") and not default) else default
            try:
                self._node.declare_parameter(name, initial, spec.descriptor())
            except InvalidParameterTypeException as err:
                problems.append(
                    f"{name} has the wrong type ({err}); give a {kind.replace('_', ' of ')} value"
                )
                continue
            except InvalidParameterValueException as err:
                problems.append(f"{name}: {_strip_reason(err)}; {_accepted(spec)}")
                continue
            try:
                values[name] = _as_python(kind, self._node.get_parameter(name).value)
            except ParameterUninitializedException:
                values[name] = [] if kind.endswith("_list") else None
        return values, problems

    def _build(self, values: Mapping[str, Any]) -> S:
        fields = {f.name for f in dataclasses.fields(self._cls)}  # type: ignore[arg-type]
        kwargs = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items() if k in fields}
        return self._cls(**kwargs)

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        with self._lock:
            candidate = dict(self._values)
            problems = []
            for p in params:
                spec = self.specs.get(p.name)
                if spec is None:
                    continue  # not ours (e.g. use_sim_time)
                kind = spec.resolved_kind()
                expected = _KINDS[kind][1]
                if p.type_ != expected:
                    problems.append(
                        f"{p.name} must be of type {expected.name}, got {p.type_.name}"
                    )
                    continue
                value = _as_python(kind, p.value)
                reason = spec.validate(value)
                if reason:
                    problems.append(reason)
                candidate[p.name] = value
            if not problems and self._cross_check is not None:
                extra = self._cross_check(candidate)
                if extra:
                    problems.append(extra)
        if problems:
            return SetParametersResult(successful=False, reason="; ".join(problems))
        return SetParametersResult(successful=True)

    def _after_set(self, params: list[Parameter]) -> None:
        with self._lock:
            changed = False
            for p in params:
                spec = self.specs.get(p.name)
                if spec is not None:
                    self._values[p.name] = _as_python(spec.resolved_kind(), p.value)
                    changed = True
            if not changed:
                return
            self.settings = self._build(self._values)
            settings = self.settings
        if self._on_change is not None:
            try:
                self._on_change(settings)
            except Exception as err:  # noqa: BLE001 - a set is acknowledged by now: the node
                # must keep running (an exception here would end its executor's spin).
                self._node.get_logger().error(
                    f"applying the new parameters failed: {type(err).__name__}: {err}")


def _strip_reason(err: Exception) -> str:
    text = str(err)
    marker = "Reason: "
    return text.split(marker, 1)[1] if marker in text else text


def _accepted(spec: ParamSpec) -> str:
    return f"accepted: [{spec.min}, {spec.max}]" if (spec.min is not None or spec.max is not None) else "see the parameter description"


def _format_problems(node_name: str, problems: Sequence[str]) -> str:
    lines = "\n  ".join(problems)
    return (
        f"node {node_name!r}: bad parameter value(s):\n  {lines}\n"
        "Fix the params file (config/gmmkvs.yaml) or the -p name:=value override."
    )
