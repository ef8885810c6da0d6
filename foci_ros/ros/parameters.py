"""ROS parameters of the planner node from the core config specs (:mod:`foci_ros.config`).

Every ``group.field`` of :class:`foci_ros.config.FociConfig` becomes one ROS parameter with a
descriptor carrying its description, range (floating point / integer), choices, length and
read-only flag, so ``ros2 param describe`` shows what ``docs/parameters.md`` does.
"""
from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from ..config import ParamSpec

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING,
          list: ParameterType.PARAMETER_DOUBLE_ARRAY}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """ROS parameter descriptor (description, range, choices, read-only) from a config spec."""
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.type], description=spec.description,
                            read_only=spec.read_only)
    if spec.type is float and spec.lo is not None:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.lo), to_value=float(spec.hi),
                                                     step=0.0)]
    if spec.type is int and spec.lo is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.lo), to_value=int(spec.hi), step=0)]
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.length:
        d.additional_constraints = f"{spec.length} numbers"
    return d


def declare_all(node, specs: dict[str, ParamSpec]) -> dict[str, Any]:
    """Declare one parameter per spec on ``node`` (overrides from YAML / -p apply); returns
    ``{name: value}`` as declared."""
    for name, spec in specs.items():
        node.declare_parameter(name, spec.default, descriptor(spec))
    return {name: node.get_parameter(name).value for name in specs}
