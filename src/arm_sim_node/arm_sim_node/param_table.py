"""Parameter tables shared by every node: one Spec per parameter, its check, its declaration.

Each package keeps its own table (name -> Spec) and validator; the per-value check and
the rclpy declaration (descriptor with description and range; an override of the wrong
type or out of range falls back to the default and is reported) live here once.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Spec:
    """A parameter: default (its type is the parameter's), meaning, range or choices."""

    default: object
    description: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple = ()
    read_only: bool = False
    """Set at start-up only (the ROS descriptor's read_only: a later set is refused)."""


def as_declared(spec: Spec, v):
    """v as the parameter declares it: an int given to a float parameter becomes a float
    (rclpy refuses an int override of a double parameter); anything else unchanged."""
    if isinstance(spec.default, float) and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    return v


def check_value(spec: Spec, v) -> str | None:
    """Why value v does not fit spec (type, choices, range), or None if it does.

    An int is accepted for a float parameter; a bool only for a bool parameter. A list
    parameter (its default a list) takes a non-empty list whose elements all have the type
    of the default's elements (a ROS array has one element type; an empty one has none),
    each in [lo, hi] if the spec has a range."""
    if isinstance(spec.default, list):
        return _check_list(spec, v)
    want, v = type(spec.default), as_declared(spec, v)
    if not isinstance(v, want) or (isinstance(v, bool) and want is not bool):
        return f"must be a {want.__name__}, got {v!r}"
    if spec.choices and v not in spec.choices:
        return f"must be one of {spec.choices}, got {v!r}"
    if spec.lo is not None and not (spec.lo <= v <= spec.hi):
        return f"must be in [{spec.lo}, {spec.hi}], got {v!r}"
    return None


def _check_list(spec: Spec, v) -> str | None:
    want = type(spec.default[0])
    if not isinstance(v, (list, tuple)) or not v or not all(type(a) is want for a in v):
        return f"must be a non-empty list of {want.__name__}s, got {v!r}"
    if spec.lo is not None and not all(spec.lo <= a <= spec.hi for a in v):
        return f"must be {want.__name__}s in [{spec.lo}, {spec.hi}], got {list(v)!r}"
    return None


def declare_table(node, table: dict[str, Spec]) -> tuple[dict, dict[str, str]]:
    """Declare every parameter of `table` on an rclpy node with its descriptor.

    Returns (values, errors): an override (YAML, --ros-args -p) that rclpy refuses (wrong
    type, out of range) is ignored, the default declared, and the reason reported."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    out, errors = {}, {}
    for name, spec in table.items():
        d = ParameterDescriptor(description=spec.description, read_only=spec.read_only)
        if spec.choices:
            d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
        elif isinstance(spec.default, bool) or isinstance(spec.default, list) or spec.lo is None:
            pass
        elif isinstance(spec.default, int):
            d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=1)]
        else:
            d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo),
                                                         to_value=float(spec.hi), step=0.0)]
        try:
            out[name] = node.declare_parameter(name, spec.default, d).value
        except Exception as e:  # rclpy's type / range checks of an override
            errors[name] = f"override ignored ({type(e).__name__}: {e})"
            out[name] = node.declare_parameter(name, spec.default, d, ignore_override=True).value
    return out, errors
