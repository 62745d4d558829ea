"""Declarative hyperparameter constraints of the estimators, in one table each.

Each estimator's accepted values sit in one mapping ``name -> [constraint, ...]`` (a value
is accepted when it satisfies any constraint of its list), as scikit-learn's
``_parameter_constraints``. The estimator validates through :func:`validate_params`, the
CLI builds its ``argparse`` types with :func:`cli_type` and the learner node its
parameter declarations from the same entries, so the three accept the same values and
reject the others with the same text (:func:`constraint_message`).

Why not ``sklearn.utils._param_validation`` itself: it is a private module (no stability
promise; its ``Interval`` types and messages changed between 1.2 and 1.4), its errors are
``InvalidParameterError`` (ValueError *and* TypeError, outside this package's error
hierarchy) with messages naming the caller, and the ROS side needs the bounds as data
(``FloatingPointRange`` / ``IntegerRange``) and text parsing for ``--k 7`` / ``theta: '0.5'``.
The part used here is about a hundred lines.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = [
    "Interval",
    "Options",
    "Boolean",
    "NoneValue",
    "K_METHODS",
    "SELECT_K_CONSTRAINTS",
    "TRAJECTORY_MODEL_CONSTRAINTS",
    "TRAINING_CONSTRAINTS",
    "describe",
    "constraint_message",
    "check_param",
    "validate_params",
    "cli_type",
    "parse_text",
    "coerce",
]


class Constraint:
    """One set of accepted values; subclasses say which and describe it in words."""

    def is_satisfied_by(self, value: Any) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def __str__(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class Interval(Constraint):
    """An integer or finite real number between bounds.

    Parameters
    ----------
    kind : {"int", "real"}
        "int": an integral number, not a bool; "real": any finite real number, not a bool
        (integers included).
    left, right : float or None
        Bounds; None is unbounded on that side.
    closed : {"both", "left", "right", "neither"}
        Which bounds belong to the interval.
    """

    kind: str
    left: float | None
    right: float | None
    closed: str = "both"

    def is_satisfied_by(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            return False
        if self.kind == "int" and not isinstance(value, numbers.Integral):
            return False
        if not math.isfinite(value):
            return False
        lo_in = self.closed in ("both", "left")
        hi_in = self.closed in ("both", "right")
        if self.left is not None and (value < self.left or (value == self.left and not lo_in)):
            return False
        if self.right is not None and (value > self.right or (value == self.right and not hi_in)):
            return False
        return True

    def __str__(self) -> str:
        what = "an integer" if self.kind == "int" else "a finite number"
        lo_in = self.closed in ("both", "left")
        hi_in = self.closed in ("both", "right")
        if self.left is not None and self.right is not None:
            return (f"{what} in {'[' if lo_in else '('}{_num(self.left)}, "
                    f"{_num(self.right)}{']' if hi_in else ')'}")
        if self.left is not None:
            return f"{what} {'>=' if lo_in else '>'} {_num(self.left)}"
        if self.right is not None:
            return f"{what} {'<=' if hi_in else '<'} {_num(self.right)}"
        return what


@dataclass(frozen=True)
class Options(Constraint):
    """One of a fixed set of strings."""

    options: tuple[str, ...]

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, str) and value in self.options

    def __str__(self) -> str:
        if len(self.options) == 1:
            return repr(self.options[0])
        return "one of " + ", ".join(repr(o) for o in self.options)


@dataclass(frozen=True)
class Boolean(Constraint):
    """True or False (numpy bools included)."""

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, (bool, np.bool_))

    def __str__(self) -> str:
        return "True or False"


@dataclass(frozen=True)
class NoneValue(Constraint):
    """None (the estimator's "choose for me")."""

    def is_satisfied_by(self, value: Any) -> bool:
        return value is None

    def __str__(self) -> str:
        return "None"


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() and abs(v) < 1e15 else repr(float(v))


# ----------------------------------------------------------------------------- tables
#: Automatic k selection methods (an integer n_components fixes k instead).
K_METHODS = ("kvs", "elbow", "bic")
#: Largest k any selection or fixed mixture may use: more components than this cannot be
#: told apart on demonstrations of a few seconds, and EM time grows with k.
MAX_K = 50

_K = Interval("int", 1, MAX_K)
_THETA = [Options(("auto",)), Interval("real", 0.0, None, closed="neither")]
# Added to the covariance diagonals in the standardised space (unit variance): 0 would
# allow singular covariances, more than 1 swamps the data's own spread.
_REG_COVAR = [Interval("real", 0.0, 1.0, closed="right")]
_SEED = [NoneValue(), Interval("int", 0, 2**31 - 1)]
_RULE = [Options(("min", "slope"))]
_SCALE = [Options(("standard", "none"))]
_POSITIVE_INT = [Interval("int", 1, None)]
_POSITIVE_REAL = [Interval("real", 0.0, None, closed="neither")]

#: Accepted values of :func:`gmmkvs_ros.learning.kselect.select_k`'s hyperparameters.
SELECT_K_CONSTRAINTS: dict[str, list[Constraint]] = {
    "k_max": [_K],
    "method": [Options(K_METHODS)],
    "theta": _THETA,
    "random_state": _SEED,
    "rule": _RULE,
    "scale": _SCALE,
    "theta_divisor": _POSITIVE_REAL,
    "n_init": _POSITIVE_INT,
    "max_iter": _POSITIVE_INT,
    "reg_covar": _REG_COVAR,
}

#: Accepted values of :class:`gmmkvs_ros.learning.model.TrajectoryModel`'s hyperparameters.
TRAJECTORY_MODEL_CONSTRAINTS: dict[str, list[Constraint]] = {
    "n_components": [Options(K_METHODS), _K],
    "k_max": [_K],
    "theta": _THETA,
    "mode": [Options(("state", "time", "phase"))],
    "stabilize": [Boolean()],
    "reg_covar": _REG_COVAR,
    "random_state": _SEED,
    "rule": _RULE,
    "scale": _SCALE,
    "n_init": _POSITIVE_INT,
    "velocity_window": _POSITIVE_REAL,
    "velocity_polyorder": [Interval("int", 1, 5)],
    "max_iter": _POSITIVE_INT,
    "theta_divisor": [NoneValue(), *_POSITIVE_REAL],
    "offset_blend": [Options(("minjerk", "linear"))],
    "start_phase": [Options(("nearest", "zero"))],
}


#: Accepted values of the demonstration preprocessing a training applies before the fit
#: (``gmmkvs train``'s --motion-threshold / --rate / --smoothing, the learner's parameters).
TRAINING_CONSTRAINTS: dict[str, list[Constraint]] = {
    "motion_threshold": [Interval("real", 0.0, 0.5, closed="right")],   # rad
    "resample_rate": [Interval("real", 0.0, 10000.0)],                   # Hz, 0: keep the samples
    "smoothing_window": [Interval("real", 0.0, 10.0)],                   # s, 0: no smoothing
}


# ----------------------------------------------------------------------------- checking
def describe(constraints: Sequence[Constraint]) -> str:
    """The accepted values in words, e.g. ``"'auto' or a finite number > 0"``."""
    return " or ".join(str(c) for c in constraints)


def constraint_message(name: str, value: Any, constraints: Sequence[Constraint]) -> str:
    """The one rejection text every front end (estimator, CLI, node) shows."""
    return f"{name}={value!r} is not valid; it must be {describe(constraints)}"


def check_param(table: Mapping[str, Sequence[Constraint]], name: str, value: Any) -> str | None:
    """Why ``value`` is not acceptable for ``name`` of ``table``, or None if it is."""
    constraints = table[name]
    if any(c.is_satisfied_by(value) for c in constraints):
        return None
    return constraint_message(name, value, constraints)


def validate_params(table: Mapping[str, Sequence[Constraint]], params: Mapping[str, Any],
                    error: type[Exception]) -> None:
    """Raise ``error`` with :func:`constraint_message` for the first unacceptable value.

    Parameters
    ----------
    table : mapping of str to list of Constraint
        The estimator's constraint table; names in ``params`` but not in ``table`` are
        not checked (validated elsewhere).
    params : mapping
        Hyperparameter values by name.
    error : type
        Exception raised (the estimator's input error, a ValueError).
    """
    for name, value in params.items():
        if name in table:
            reason = check_param(table, name, value)
            if reason:
                raise error(reason)


def parse_text(table: Mapping[str, Sequence[Constraint]], name: str, text: str) -> Any:
    """A command-line / parameter-file text as the value the table may accept.

    ``"auto"`` stays a string if an option, ``"7"`` becomes 7 if an integer is accepted,
    ``"0.5"`` 0.5 if a real number is; anything else is returned as given, so that
    :func:`check_param` names it in its rejection.
    """
    stripped = text.strip()
    constraints = table[name]
    if any(isinstance(c, Options) and stripped.lower() in c.options for c in constraints):
        return stripped.lower()
    kinds = {c.kind for c in constraints if isinstance(c, Interval)}
    if "int" in kinds:
        try:
            return int(stripped)
        except ValueError:
            pass
    if "real" in kinds:
        try:
            return float(stripped)
        except ValueError:
            pass
    return text


def coerce(table: Mapping[str, Sequence[Constraint]], name: str, value: Any,
           error: type[Exception]) -> Any:
    """``value`` (text is parsed by :func:`parse_text`) if the table accepts it, else raise.

    The one way a text (``--theta 0.5``, ``theta: '0.5'``) or a value becomes a
    hyperparameter: the CLI types, the learner node and its training all call this.
    """
    if isinstance(value, str):
        value = parse_text(table, name, value)
    reason = check_param(table, name, value)
    if reason:
        raise error(reason)
    return value


def cli_type(table: Mapping[str, Sequence[Constraint]], name: str, error: type[Exception]):
    """An argparse ``type=`` for ``name``: :func:`coerce` raising ``error`` (ArgumentTypeError)."""

    def parse(text: str) -> Any:
        return coerce(table, name, text, error)

    parse.__name__ = name  # argparse names the type in its "invalid <name> value" text
    return parse
