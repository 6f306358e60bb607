"""Validation of rack commands at the drive: the last line of defence before a servo moves.

Limits are enforced in three places (architecture.md): the controller, and here in the driver
and the simulator, on every command. A refused command changes nothing: the caller keeps its
last good command and state.
"""

import numpy as np

from ..kinematics import RACK_NAMES, KinematicsError, configuration_from_racks

_VELOCITY_SLACK = 1.05  # commands may exceed the velocity limit by rounding, not more


class CommandError(ValueError):
    """A rack command that must not be applied; the message says what and what is allowed."""


def validate_rack_command(geometry, names, position, velocity=(), acceleration=(),
                          initial=None):
    """Check a rack command; return (positions (6,), velocities (6,), configuration (5,)).

    Positions and velocities are in rack order; the configuration is the rack-space estimate
    the limits were checked on.

    Parameters
    ----------
    geometry : ArmGeometry
    names : sequence of str
        Rack names, any order; exactly the six of :data:`RACK_NAMES`.
    position, velocity, acceleration : sequences of float
        One entry per name (velocity and acceleration may be empty: zero).
    initial : ndarray (5,), optional
        A nearby configuration (the last accepted command's) to start the limit check from.

    Raises
    ------
    CommandError
        For unknown or missing names, mismatched lengths, non-finite values, a velocity above
        the rack limit, or rack positions outside the arm (L range, bend limit).
    """
    names = list(names)
    if sorted(names) != sorted(RACK_NAMES) or len(names) != 6:
        raise CommandError('rack command names must be exactly %s (any order), got %s'
                           % (', '.join(RACK_NAMES), names))
    order = [names.index(n) for n in RACK_NAMES]
    arrays = {}
    for label, values, optional in (('position', position, False), ('velocity', velocity, True),
                                    ('acceleration', acceleration, True)):
        values = np.asarray(values, dtype=float)
        if optional and values.size == 0:
            arrays[label] = np.zeros(6)
            continue
        if values.shape != (6,):
            raise CommandError('rack command %s needs 6 entries (one per name), got %d'
                               % (label, values.size))
        if not np.all(np.isfinite(values)):
            raise CommandError('rack command %s must be finite, got %s' % (label, values))
        arrays[label] = values[order]
    vmax = geometry.rack_max_velocity
    if np.max(np.abs(arrays['velocity'])) > vmax * _VELOCITY_SLACK:
        raise CommandError('rack velocity %.4g m/s exceeds the limit %.4g m/s'
                           % (np.max(np.abs(arrays['velocity'])), vmax))
    return arrays['position'], arrays['velocity'], _check_configuration(
        geometry, arrays['position'], initial)


def _check_configuration(geometry, q, initial):
    try:
        # 1e-7 m, a seventieth of an encoder count, decides the limits well enough; from a warm
        # start it takes two Gauss-Newton steps.
        return configuration_from_racks(geometry, q, nodes=8, tol=1e-7, initial=initial).x
    except KinematicsError as exc:
        raise CommandError('rack positions refused: %s' % exc) from None


class RackCommandValidator:
    """validate_rack_command for a stream: each check starts from the last accepted command.

    Calling it returns (positions (6,), velocities (6,)) in rack order or raises CommandError;
    a refused command leaves the warm start as it was.
    """

    def __init__(self, geometry):
        self.geometry = geometry
        self._last = None

    def __call__(self, names, position, velocity=(), acceleration=()):
        """Check one command of the stream (see validate_rack_command)."""
        positions, velocities, x = validate_rack_command(
            self.geometry, names, position, velocity, acceleration, self._last)
        self._last = x
        return positions, velocities
