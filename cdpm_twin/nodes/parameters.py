"""The nodes' parameters, declared from one table each: (default, description, bounds).

`declare_table` declares every entry with a descriptor (read-only unless named in `runtime`;
the floating-point or integer range from its bounds) and returns the values. It stops
start-up (StartupError naming the key) on a key the table does not know (rclpy would ignore
a misspelt override, which would silently keep its default), a non-finite float, an integer
given for a float, and anything rclpy refuses (a value out of range, a wrong type).
"""
from __future__ import annotations

import math

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter

from .node_runner import StartupError


def declare_table(node, table: dict, runtime=frozenset()) -> dict:
    """Declare every parameter of `table` on `node`; name -> value."""
    overrides = getattr(node, '_parameter_overrides', {})
    unknown = sorted(set(overrides) - set(table) - {'use_sim_time'})
    if unknown:
        raise StartupError(f"parameter '{unknown[0]}': unknown (a typo?); known: "
                           + ', '.join(table))
    values = {}
    for name, (default, description, bounds) in table.items():
        descriptor = ParameterDescriptor(description=description,
                                         read_only=name not in runtime)
        if isinstance(default, float):
            given = overrides[name].value if name in overrides else default
            if isinstance(given, float) and not math.isfinite(given):
                raise StartupError(f"parameter '{name}': must be finite, got {given}")
            if isinstance(given, int) and not isinstance(given, bool):
                raise StartupError(f"parameter '{name}': expected a floating-point "
                                   f'number, got the integer {given} (write {given}.0)')
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=bounds[0], to_value=bounds[1], step=0.0)]
        elif isinstance(default, int) and not isinstance(default, (bool, Parameter.Type)) \
                and bounds is not None:
            descriptor.integer_range = [IntegerRange(from_value=bounds[0],
                                                     to_value=bounds[1], step=1)]
        try:
            values[name] = node.declare_parameter(name, default, descriptor).value
        except ParameterException as error:
            raise StartupError(f"parameter '{name}': {error}") from None
    return values
