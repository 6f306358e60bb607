"""Validation of rack commands at the drive: the last line of defence before a servo moves.

Limits are enforced in three places (architecture.md): the controller, and here in the driver
and the simulator, on every command. A refused command changes nothing: the caller keeps its
last good command and state.
"""

import array
import copy

import numpy as np

from ..kinematics import RACK_NAMES, KinematicsError, configuration_from_racks
from ..kinematics.configuration import limit_clearance
from ..kinematics.stream import RackStream

_VELOCITY_SLACK = 1.05  # commands may exceed the velocity limit by rounding, not more
# [m] how far a command may lie from every consistent rack set (the sixth condition). The
# controller's straight-line rack strategy breaks it by about 1 um; a command a millimetre off
# strains rigid racks by what no shape can take up, and is a bad command, not a path.
MAX_INCONSISTENCY = 1e-3


class CommandError(ValueError):
    """A rack command that must not be applied; the message says what and what is allowed."""


def validate_rack_command(geometry, names, position, velocity=(), acceleration=(),
                          initial=None, max_inconsistency=MAX_INCONSISTENCY):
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
    max_inconsistency : float
        Largest distance [m] of any rack from the nearest consistent rack set.

    Raises
    ------
    CommandError
        For unknown or missing names, mismatched lengths, non-finite values, a velocity above
        the rack limit, rack positions outside the arm (L range, bend limit), or a rack set
        further than ``max_inconsistency`` from every consistent one.
    """
    positions, velocities = checked_fields(geometry, names, position, velocity, acceleration)
    return positions, velocities, _check_configuration(geometry, positions, initial,
                                                       max_inconsistency)


def checked_fields(geometry, names, position, velocity=(), acceleration=(), orders=None):
    """The cheap part of :func:`validate_rack_command`: names, sizes, finite, the velocity limit.

    ``orders``, a dict the caller keeps (a stream's validator), remembers the rack order of each
    valid name sequence seen (at most 6! = 720; a stream sends the same one every cycle).
    Returns (positions (6,), velocities (6,)) in rack order; raises CommandError.
    """
    order = _rack_order(names, {} if orders is None else orders)
    arrays = []
    for label, values, optional in (('position', position, False), ('velocity', velocity, True),
                                    ('acceleration', acceleration, True)):
        values = np.array(values, dtype=float)    # a copy: the caller keeps its own
        if optional and values.size == 0:
            arrays.append(np.zeros(6))
            continue
        if values.shape != (6,):
            raise CommandError('rack command %s needs 6 entries (one per name), got %d'
                               % (label, values.size))
        if not np.isfinite(values).all():
            raise CommandError('rack command %s must be finite, got %s' % (label, values))
        arrays.append(values if order is None else values[order])
    speed, vmax = float(np.abs(arrays[1]).max()), geometry.rack_max_velocity
    if speed > vmax * _VELOCITY_SLACK:
        raise CommandError('rack velocity %.4g m/s exceeds the limit %.4g m/s' % (speed, vmax))
    return arrays[0], arrays[1]


def _rack_order(names, orders):
    """Indices that put ``names`` in rack order (None: already in it); kept in ``orders``."""
    try:
        return orders[tuple(names)]
    except (TypeError, KeyError):
        pass
    names = list(names)
    if any(not isinstance(n, str) for n in names):
        raise CommandError('rack command names must be strings, got %r' % (names[:8],))
    if sorted(names) != sorted(RACK_NAMES) or len(names) != 6:
        raise CommandError('rack command names must be exactly %s (any order), got %s'
                           % (', '.join(RACK_NAMES), names))
    order = [names.index(n) for n in RACK_NAMES]
    orders[tuple(names)] = order = None if order == list(range(6)) else order
    return order


def _check_configuration(geometry, q, initial, max_inconsistency):
    try:
        # 1e-7 m, a seventieth of an encoder count, decides the limits well enough; from a warm
        # start it takes two Gauss-Newton steps.
        est = configuration_from_racks(geometry, q, nodes=8, tol=1e-7, initial=initial)
    except KinematicsError as exc:
        raise CommandError('rack positions refused: %s' % exc) from None
    # The limits hold for the configuration found, so it must be the command's own: a solve
    # that could not move from its warm start leaves a large residual, and is refused here.
    off = float(np.max(np.abs(est.residual_vector)))
    if not off <= max_inconsistency:
        raise CommandError('rack positions refused: %.4g m from every consistent rack set (at '
                           'most %.4g m allowed): no shape of the arm has these racks'
                           % (off, max_inconsistency))
    return est.x


_KEPT = (list, array.array, np.ndarray)   # how commands arrive (rclpy, stream_codec)


def _kept(field):
    """A command field as kept for comparison: a copy, or None for kinds outside _KEPT.

    A read-only array (the stream codec's view of a message's bytes) needs no copy.
    """
    if isinstance(field, np.ndarray) and not field.flags.writeable:
        return field
    return copy.copy(field) if isinstance(field, _KEPT) else None


def _copied_fields(fields):
    """The command fields (names, position, velocity, acceleration) as kept for comparison."""
    return tuple(_kept(f) for f in fields)


def _same_fields(kept, fields):
    """Whether a command's fields equal the kept ones.

    Only fields of the kinds in _KEPT compare (anything else is never the same); NaN never
    equals itself, but one read-only array is the same as itself (the kept values were
    accepted, so finite; _kept holds such arrays without a copy already). The positions
    first: in motion they are what differs.
    """
    for k in (1, 2, 3, 0):
        a, b = kept[k], fields[k]
        if a is b and isinstance(a, np.ndarray) and not a.flags.writeable:
            continue      # one read-only view (the codec's repeated message): the same values
        if a is None or type(a) is not type(b):
            return False
        if isinstance(b, np.ndarray):
            if a.shape != b.shape or not (a == b).all():
                return False
        elif a != b:
            return False
    return True


class RackCommandValidator:
    """validate_rack_command for a stream, in tens of microseconds per command.

    Each command is tried with chord steps of a :class:`RackStream` from the last accepted
    one (two or three rack evaluations), converged to ``CONVERGE`` of rack. They accept it when
    their estimate lies clear of every limit (``LENGTH_CLEARANCE``, ``BEND_CLEARANCE``: over
    twenty times what ``CONVERGE`` can move L or rho |u| at the shortest L) and the command is
    within half of ``max_inconsistency`` of the consistent rack sets. Anything
    else (the first command, a jump, a command near a limit or off the consistent sets, and
    periodically) gets the full check of :func:`validate_rack_command` from the last accepted
    configuration, which decides and words every refusal: the refusals are the full check's.

    Calling it returns (positions (6,), velocities (6,)) in rack order or raises CommandError;
    a refused command leaves the warm start as it was. ``full_checks`` counts the full checks.
    """

    CONVERGE = 1e-7           # [m] of rack: the full check's own tolerance
    LENGTH_CLEARANCE = 1e-5   # [m] of L from either end of its range
    BEND_CLEARANCE = 1e-4     # of rho |u| below the bend limit

    def __init__(self, geometry, max_inconsistency=MAX_INCONSISTENCY):
        self.geometry = geometry
        self.max_inconsistency = max_inconsistency
        self._stream = RackStream(geometry, nodes=8, reanchor_step=2e-3)
        self._orders = {}
        self.full_checks = 0
        self._last = None      # (fields, positions, velocities) of the last accepted command

    def __call__(self, names, position, velocity=(), acceleration=()):
        """Check one command of the stream (see validate_rack_command)."""
        fields = (names, position, velocity, acceleration)
        if self._last is not None and _same_fields(self._last[0], fields):
            # A holding controller sends the same command every cycle: the same answer.
            return self._last[1].copy(), self._last[2].copy()
        positions, velocities = checked_fields(self.geometry, names, position, velocity,
                                               acceleration, self._orders)
        self._last = None
        if self._clear(self._stream.propose(positions, self.CONVERGE)):
            self._stream.accept()
        else:
            self.full_checks += 1
            try:
                x = _check_configuration(self.geometry, positions, self._stream.x,
                                         self.max_inconsistency)
            except CommandError:
                if self._stream.x is None:
                    raise
                # After a jump the warm start can lead the solve into another minimum, outside
                # the arm: a refusal is decided from the cold start, as the one-off check does.
                x = _check_configuration(self.geometry, positions, None,
                                         self.max_inconsistency)
            self._stream.anchor(positions, initial=x)
        self._last = (_copied_fields(fields), positions.copy(), velocities.copy())
        return positions, velocities

    def _clear(self, proposed):
        """Whether a chord step's estimate decides acceptance with margin."""
        if proposed is None:
            return False
        x, _, vector = proposed
        length, bend = limit_clearance(self.geometry, x)
        return (length > self.LENGTH_CLEARANCE and bend > self.BEND_CLEARANCE
                and float(np.abs(vector).max()) <= 0.5 * self.max_inconsistency)
