"""CiA 402 modes of operation: one object per mode, both sides of the bus, registered in one place.

A mode knows

- its code (object 0x6060) and the set-point object its RPDO carries after the controlword,
- on the master's side: the controlword bits it adds while enabled and the set-point values it
  sends each cycle from the commanded rack positions (and velocities),
- on the emulated drive's side: what a rising "new set-point" bit does, the velocity the motor
  runs at, and the mode-specific statusword bits.

The master, the drive policy, the settings and the emulated drives take everything from
:data:`MODES`; a new mode is one class registered with :func:`register`. Counts and counts per
second throughout (the drive's units).
"""

import numpy as np

from . import cia402 as p402

# Cyclic synchronous velocity: the master closes the position loop. Its gain [1/s] is a fraction
# of the cycle rate (an eighth: a stable discrete loop with margin for a cycle of delay).
CSV_GAIN_PER_RATE = 0.125


class DriveMode:
    """Base of the modes; the defaults are those of a mode that holds the motor."""

    name = ''
    code = 0
    description = ''
    setpoint_object = p402.TARGET_POSITION
    commandable = True        # a mode the driver can stream rack commands in

    @property
    def rpdo(self):
        """Objects of RPDO1: the controlword, then the set-point."""
        return (p402.CONTROLWORD, self.setpoint_object)

    # ------------------------------------------------------------------------ master side
    def controlword_bits(self, cycle):
        """Bits added to the controlword in operation enabled, cycle ``cycle``."""
        return 0

    def setpoints(self, target, velocity, actual, rate):
        """The set-point values (6,) sent this cycle.

        ``target`` and ``actual`` positions [counts], ``velocity`` commanded [counts/s], the
        cycle ``rate`` [Hz].
        """
        return target

    # ------------------------------------------------------------------------ drive side
    def on_controlword(self, drive, word, rising):
        """The drive received ``word``; ``rising``: bit 4 rose while operation enabled."""
        drive.homed = False

    def motor_velocity(self, drive, dt):
        """The velocity [counts/s] the motor is driven at while operation enabled."""
        return 0.0

    def status_bits(self, drive):
        """Mode-specific statusword bits while operation enabled."""
        return 0


MODES = {}
_BY_CODE = {}


def register(cls):
    """Class decorator: one instance of the mode, known by its name and code."""
    mode = cls()
    if mode.name in MODES or mode.code in _BY_CODE:
        raise ValueError('mode %r (%d) is registered twice' % (mode.name, mode.code))
    MODES[mode.name] = _BY_CODE[mode.code] = mode
    return cls


def by_code(code):
    """The registered mode of 0x6060 value ``code``, or None."""
    return _BY_CODE.get(code)


def commandable_names():
    """Names of the modes rack commands can be streamed in (the driver's ``mode`` choices)."""
    return tuple(name for name, m in MODES.items() if m.commandable)


@register
class CyclicSynchronousPosition(DriveMode):
    """CSP (8): the drive follows the position sent every SYNC."""

    name, code = 'csp', p402.MODE_CSP
    description = 'cyclic synchronous position'

    def motor_velocity(self, drive, dt):
        drive.setpoint = drive.clamp(drive.od[p402.TARGET_POSITION[:2]])
        return (drive.setpoint - drive.position) / max(drive.lag, dt)

    def status_bits(self, drive):
        target = drive.od[p402.TARGET_POSITION[:2]]
        limited = p402.SW_INTERNAL_LIMIT if drive.clamp(target) != target else 0
        return p402.SW_OP_SPECIFIC_12 | limited        # bit 12: the drive follows the command


@register
class ProfilePosition(DriveMode):
    """PP (1): a new set-point every other cycle, replacing the running one at once."""

    name, code = 'pp', p402.MODE_PP
    description = 'profile position (fallback)'

    def controlword_bits(self, cycle):
        return p402.CW_CHANGE_IMMEDIATELY | (p402.CW_NEW_SETPOINT if cycle % 2 else 0)

    def on_controlword(self, drive, word, rising):
        super().on_controlword(drive, word, rising)
        if rising:
            drive.setpoint = drive.clamp(drive.od[p402.TARGET_POSITION[:2]])
            drive.setpoint_acknowledged = True

    def motor_velocity(self, drive, dt):
        return drive.profile_velocity(dt)

    def status_bits(self, drive):
        return p402.SW_OP_SPECIFIC_12 if drive.setpoint_acknowledged else 0


@register
class CyclicSynchronousVelocity(DriveMode):
    """CSV (9): the drive follows a velocity sent every SYNC; the master closes the position loop.

    Velocity = commanded velocity + gain * (commanded position - actual position), the gain
    ``CSV_GAIN_PER_RATE`` times the cycle rate. The drive stops at its software limits.
    """

    name, code = 'csv', p402.MODE_CSV
    description = 'cyclic synchronous velocity'
    setpoint_object = p402.TARGET_VELOCITY

    def setpoints(self, target, velocity, actual, rate):
        correction = CSV_GAIN_PER_RATE * rate * (np.asarray(target, dtype=float) - actual)
        return np.rint(np.asarray(velocity, dtype=float) + correction)

    def motor_velocity(self, drive, dt):
        wanted = float(drive.od[p402.TARGET_VELOCITY[:2]])
        drive.setpoint = drive.position           # "target reached": the velocity is held
        low, high = drive.od[p402.SOFT_LIMIT_MIN[:2]], drive.od[p402.SOFT_LIMIT_MAX[:2]]
        if (wanted > 0 and drive.position >= high) or (wanted < 0 and drive.position <= low):
            return 0.0
        return wanted

    def status_bits(self, drive):
        return p402.SW_OP_SPECIFIC_12                   # bit 12: the velocity is followed


@register
class Homing(DriveMode):
    """Homing (6), method 37 only: the current position becomes the home offset."""

    name, code = 'homing', p402.MODE_HOMING
    description = 'homing (method 37: current position)'
    commandable = False

    def on_controlword(self, drive, word, rising):
        if rising and drive.od[p402.HOMING_METHOD[:2]] == p402.HOMING_CURRENT_POSITION:
            drive.position = drive.setpoint = float(drive.od[p402.HOME_OFFSET[:2]])
            drive.velocity = 0.0
            drive.homed = True

    def status_bits(self, drive):
        return p402.SW_OP_SPECIFIC_12 | p402.SW_TARGET_REACHED if drive.homed else 0
