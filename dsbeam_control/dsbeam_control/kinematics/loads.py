"""Loads on the backbone and the statics' refusal: shared by the statics and the contact model.

A leaf module (no import of the solvers), so that :mod:`.statics` and :mod:`.contact` both use it
without importing each other in a circle.
"""

import dataclasses

import numpy as np

from .validation import KinematicsError, finite_array, finite_scalar


class StaticsError(KinematicsError):
    """The statics problem has no (converged, valid) solution; the reason says why."""


@dataclasses.dataclass(frozen=True)
class PointLoad:
    """A force [N] in dsbeam_base applied to the backbone at arc length s [m]."""

    s: float
    force: np.ndarray


def parse_loads(loads, length=None):
    """Validate loads given as PointLoad or {"s": s, "force": [fx, fy, fz]}; return PointLoads."""
    out = []
    for i, load in enumerate(loads):
        if isinstance(load, PointLoad):
            s, force = load.s, load.force
        elif isinstance(load, dict):
            if set(load) - {'s', 'force'} or not {'s', 'force'} <= set(load):
                raise KinematicsError('load %d must have exactly the keys "s" and "force", got %s'
                                      % (i, sorted(load)))
            s, force = load['s'], load['force']
        else:
            raise KinematicsError('load %d must be {"s": s, "force": [fx, fy, fz]}, got %r'
                                  % (i, load))
        s = finite_scalar('load %d arc length s' % i, s)
        force = finite_array('load %d force' % i, force, (3,))
        if s < 0 or (length is not None and s > length * (1 + 1e-12)):
            raise KinematicsError('load %d at s = %.6g m is outside the arm [0, L = %.6g] m'
                                  % (i, s, length if length is not None else float('nan')))
        out.append(PointLoad(min(s, length) if length is not None else s, force))
    return out
