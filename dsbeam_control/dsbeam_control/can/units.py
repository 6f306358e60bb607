"""Rack metres to motor encoder counts and back, per rack.

counts = sign * q * counts_per_metre + offset, with counts_per_metre = encoder resolution *
gear ratio / (2 pi pinion radius): one pinion turn moves the rack by its pitch circumference and
takes ``gear_ratio`` motor turns of ``encoder_resolution`` counts each.
"""

import math

import numpy as np

INT32 = (-2 ** 31, 2 ** 31 - 1)


class RackScaling:
    """Unit conversion for the six racks (vectorised over the racks).

    Parameters
    ----------
    pinion_radius : float
        Pitch radius of the rack pinion [m].
    gear_ratio : float
        Motor turns per pinion turn [1].
    encoder_resolution : int
        Encoder counts per motor turn.
    sign : array_like (6,)
        +1 or -1 per rack: the motor direction that extends the rack.
    offset : array_like (6,)
        Counts at rack position 0 per rack (set by homing).
    """

    def __init__(self, pinion_radius, gear_ratio, encoder_resolution, sign, offset):
        for name, value in (('pinion_radius', pinion_radius), ('gear_ratio', gear_ratio),
                            ('encoder_resolution', encoder_resolution)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError('%s must be a positive finite number, got %r' % (name, value))
        sign = np.asarray(sign, dtype=float)
        offset = np.asarray(offset, dtype=float)
        if sign.shape != (6,) or not np.all(np.abs(sign) == 1):
            raise ValueError('rack_sign must be six entries of +1 or -1, got %s' % (sign,))
        if offset.shape != (6,) or not np.all(np.isfinite(offset)) or np.any(offset != np.round(
                offset)):
            raise ValueError('rack_offset must be six integer counts, got %s' % (offset,))
        self.counts_per_metre = encoder_resolution * gear_ratio / (2 * math.pi * pinion_radius)
        self.sign = sign
        self.offset = offset

    def to_counts(self, metres):
        """Positions [m] (6,) to counts (6,) int64, rounded to the nearest count.

        Raises ValueError when a position does not fit the drives' 32-bit position objects.
        """
        counts = np.round(self.sign * np.asarray(metres, dtype=float) * self.counts_per_metre
                          + self.offset)
        if not np.all(np.isfinite(counts)) or counts.min() < INT32[0] or counts.max() > INT32[1]:
            raise ValueError('rack positions %s m do not fit 32-bit encoder counts' % (metres,))
        return counts.astype(np.int64)

    def to_metres(self, counts):
        """Counts (6,) to positions [m] (6,)."""
        return (np.asarray(counts, dtype=float) - self.offset) * self.sign / self.counts_per_metre

    def velocity_to_counts(self, metres_per_second):
        """Velocities [m/s] (6,) to counts/s (6,) float."""
        return self.sign * np.asarray(metres_per_second, dtype=float) * self.counts_per_metre

    def velocity_to_metres(self, counts_per_second):
        """Velocities counts/s (6,) to [m/s] (6,)."""
        return np.asarray(counts_per_second, dtype=float) * self.sign / self.counts_per_metre

    @property
    def metres_per_count(self):
        """Rack travel of one count [m]."""
        return 1.0 / self.counts_per_metre
