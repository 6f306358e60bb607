"""The nodes' one parameter style: a declared table, checked at start-up and on every change.

Each node lists its parameters as :class:`Param` rows (name, default, range or choices,
description, read-only or not). :func:`declare_table` declares them with descriptors that carry
the range, and registers one on-set callback that refuses a value outside its choices with a
reason (ranges are enforced by rclpy from the descriptors) and then hands each accepted change
to the node. A bad start-up value ends the node with one line (``GuardedNode``); a bad change
at run time is refused with the reason and changes nothing.
"""

import dataclasses

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)


@dataclasses.dataclass(frozen=True)
class Param:
    """One parameter: ``low``/``high`` for numbers, ``choices`` for text; read-only by default."""

    name: str
    default: object
    description: str
    low: float = None
    high: float = None
    choices: tuple = ()
    read_only: bool = True

    def descriptor(self):
        """The ParameterDescriptor: its range, and the choices in its description."""
        text = self.description
        if self.choices:
            text += ' (one of: %s)' % ', '.join(self.choices)
        out = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.low is not None and isinstance(self.default, float):
            out.floating_point_range = [FloatingPointRange(from_value=float(self.low),
                                                           to_value=float(self.high))]
        elif self.low is not None and isinstance(self.default, int):
            out.integer_range = [IntegerRange(from_value=int(self.low), to_value=int(self.high))]
        return out

    def problem(self, value):
        """Why ``value`` is refused (outside the choices), or None."""
        if self.choices and value not in self.choices:
            return '%s must be one of %s, got %r' % (self.name, ', '.join(self.choices), value)
        return None


def declare_table(node, table, on_change=None):
    """Declare the rows of ``table`` on ``node``; return their values by name.

    ``on_change(name, value)`` is called for every accepted change of a writable parameter once
    the table is declared (start-up values are read from the returned dict instead).
    """
    rows = {row.name: row for row in table}
    declared = []

    def check(params):
        for p in params:
            row = rows.get(p.name)
            reason = row.problem(p.value) if row is not None else None
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        if on_change is not None and len(declared) == len(rows):
            for p in params:
                if p.name in rows and not rows[p.name].read_only:
                    on_change(p.name, p.value)
        return SetParametersResult(successful=True)
    # Registered first, so that start-up values go through the same check.
    node.add_on_set_parameters_callback(check)
    for row in table:
        node.declare_parameter(row.name, row.default, row.descriptor())
        declared.append(row.name)
    return {row.name: node.get_parameter(row.name).value for row in table}


def table_defaults(table):
    """{name: default} of a table (what a node's ``config/*.yaml`` must agree with)."""
    return {row.name: row.default for row in table}
