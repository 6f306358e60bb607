"""The CAN bus budget of one control cycle: frames, bits with worst-case stuffing, bus load.

Classic CAN, 11-bit identifiers. A data frame with n data bytes has 47 + 8 n bits on the wire
(SOF, identifier, RTR, IDE, r0, DLC, data, CRC, delimiters, ACK, EOF, intermission). Bit stuffing
inserts one bit after five equal bits in the 34 + 8 n bits from SOF to the end of the CRC; the
worst case is one stuff bit per four bits after the first: floor((34 + 8 n - 1) / 4).
"""

import dataclasses


def frame_bits(data_bytes, worst_case=True):
    """Bits on the wire of a classic 11-bit-identifier data frame with ``data_bytes`` bytes."""
    if isinstance(data_bytes, bool) or not isinstance(data_bytes, int) or not 0 <= data_bytes <= 8:
        raise ValueError('a classic CAN frame carries 0..8 data bytes, got %r' % (data_bytes,))
    nominal = 47 + 8 * data_bytes
    return nominal + ((34 + 8 * data_bytes - 1) // 4 if worst_case else 0)


@dataclasses.dataclass(frozen=True)
class BusBudget:
    """Frames and bits of one cycle for a PDO mapping, and the resulting rate limits.

    Attributes
    ----------
    frame_bytes : tuple of int
        Data bytes of each frame sent in one cycle (SYNC, RPDOs, TPDOs).
    bitrate : float
        [bit/s].
    background_bits_per_second : float
        Traffic that does not scale with the rate (heartbeats) [bit/s].
    """

    frame_bytes: tuple
    bitrate: float
    background_bits_per_second: float = 0.0

    @property
    def frames_per_cycle(self):
        """Frames on the bus per control cycle."""
        return len(self.frame_bytes)

    @property
    def bits_per_cycle(self):
        """Worst-case bits per cycle (stuffing included)."""
        return sum(frame_bits(n) for n in self.frame_bytes)

    def load(self, rate):
        """Worst-case bus load at control rate ``rate`` [Hz], fraction of capacity."""
        return (self.bits_per_cycle * rate + self.background_bits_per_second) / self.bitrate

    def max_rate(self, ceiling=1.0):
        """Highest control rate [Hz] whose worst-case load stays at or below ``ceiling``."""
        return max(0.0, (ceiling * self.bitrate - self.background_bits_per_second)
                   / self.bits_per_cycle)

    def check_rate(self, rate, ceiling):
        """Raise ValueError with the figures when ``rate`` needs more than ``ceiling``."""
        if self.load(rate) > ceiling:
            raise ValueError(
                'control rate %.6g Hz needs %.1f %% of the %.6g bit/s bus (%d frames, %d bits per '
                'cycle with worst-case stuffing); the bus-load ceiling %.0f %% allows at most '
                '%.1f Hz: lower the rate, raise the bitrate, or raise bus_load_ceiling'
                % (rate, 100 * self.load(rate), self.bitrate, self.frames_per_cycle,
                   self.bits_per_cycle, 100 * ceiling, self.max_rate(ceiling)))


def cycle_budget(rpdo_bytes, tpdo_bytes, drives, bitrate, heartbeat_period=None,
                 periodic=(), master_heartbeat_period=None):
    """The budget of one cycle: a SYNC, each drive's cyclic RPDOs and TPDOs, plus background.

    Parameters
    ----------
    rpdo_bytes, tpdo_bytes : sequence of int
        Data bytes of each cyclic RPDO and TPDO of one drive (from its PDO mapping).
    drives : int
    bitrate : float [bit/s]
    heartbeat_period : float or None
        Producer heartbeat period of every drive [s].
    master_heartbeat_period : float or None
        The master's own heartbeat period [s] (one frame for the bus).
    periodic : sequence of (data bytes, period [s])
        Other frames each drive sends at a fixed period (event-timer PDOs).
    """
    if not bitrate > 0:
        raise ValueError('bitrate must be positive, got %r' % (bitrate,))
    frames = (0,) + tuple(rpdo_bytes) * drives + tuple(tpdo_bytes) * drives
    background = drives * frame_bits(1) / heartbeat_period if heartbeat_period else 0.0
    background += drives * sum(frame_bits(n) / period for n, period in periodic)
    if master_heartbeat_period:
        background += frame_bits(1) / master_heartbeat_period
    return BusBudget(frames, float(bitrate), background)
