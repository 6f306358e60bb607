"""CiA 402 drive profile: the power state machine, controlword commands, statusword decoding.

Both sides use this module: the master decodes statuswords and picks controlwords, the emulated
drive applies controlwords with :func:`apply_controlword`. Object indices and bit layouts follow
CiA 402 (IEC 61800-7-201).
"""

import enum

# Objects of the drive profile used here (index, subindex, size [bytes], signed).
ABORT_CONNECTION_OPTION = (0x6007, 0, 2, True)   # what the drive does on a lost master
ERROR_CODE = (0x603F, 0, 2, False)
CONTROLWORD = (0x6040, 0, 2, False)
STATUSWORD = (0x6041, 0, 2, False)
QUICK_STOP_OPTION = (0x605A, 0, 2, True)         # how a quick stop ends
FAULT_REACTION_OPTION = (0x605E, 0, 2, True)     # how the fault reaction brakes
MODES_OF_OPERATION = (0x6060, 0, 1, True)
MODES_DISPLAY = (0x6061, 0, 1, True)
POSITION_ACTUAL = (0x6064, 0, 4, True)
VELOCITY_ACTUAL = (0x606C, 0, 4, True)
TARGET_POSITION = (0x607A, 0, 4, True)
TARGET_VELOCITY = (0x60FF, 0, 4, True)           # CSV set-point [counts/s]
HOME_OFFSET = (0x607C, 0, 4, True)
SOFT_LIMIT_MIN = (0x607D, 1, 4, True)
SOFT_LIMIT_MAX = (0x607D, 2, 4, True)
MAX_PROFILE_VELOCITY = (0x607F, 0, 4, False)
PROFILE_VELOCITY = (0x6081, 0, 4, False)
PROFILE_ACCELERATION = (0x6083, 0, 4, False)
PROFILE_DECELERATION = (0x6084, 0, 4, False)
QUICK_STOP_DECELERATION = (0x6085, 0, 4, False)
HOMING_METHOD = (0x6098, 0, 1, True)
INTERPOLATION_PERIOD = (0x60C2, 1, 1, False)   # mantissa; 0x60C2:2 is the power of ten
INTERPOLATION_EXPONENT = (0x60C2, 2, 1, True)
SUPPORTED_DRIVE_MODES = (0x6502, 0, 4, False)

# 0x6007 abort connection option codes (CiA 402): the drive's reaction to a lost master.
ABORT_CONNECTION_NONE, ABORT_CONNECTION_FAULT = 0, 1
ABORT_CONNECTION_DISABLE_VOLTAGE, ABORT_CONNECTION_QUICK_STOP = 2, 3
# 0x605A quick stop option codes: 0 disable drive function (no braking), 1 / 2 brake on the
# slow-down / quick-stop ramp then switch on disabled (2 is CiA 402's default), 5 / 6 the same
# ramps and stay in QUICK STOP ACTIVE (holding, power on).
QUICK_STOP_DISABLE, QUICK_STOP_SLOW_TO_DISABLED, QUICK_STOP_RAMP_TO_DISABLED = 0, 1, 2
QUICK_STOP_SLOW_AND_HOLD, QUICK_STOP_RAMP_AND_HOLD = 5, 6
QUICK_STOP_OPTIONS = (0, 1, 2, 5, 6)      # the ones the emulated drive implements
# 0x605E fault reaction option codes: 0 disable drive (coast), 1 slow-down ramp, 2 quick-stop
# ramp (the emulated drive's default).
FAULT_REACTION_DISABLE, FAULT_REACTION_SLOW_DOWN, FAULT_REACTION_QUICK_STOP_RAMP = 0, 1, 2

# Modes of operation (0x6060) the stack uses; what each does is its object in modes.py.
MODE_PP, MODE_HOMING, MODE_CSP, MODE_CSV = 1, 6, 8, 9
HOMING_CURRENT_POSITION = 37   # CiA 402 method 37: the current position becomes home

# Controlword commands (bits 0..3 and 7).
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080
CW_NEW_SETPOINT = 0x0010          # PP: new set-point; homing: start homing
CW_CHANGE_IMMEDIATELY = 0x0020    # PP: the new set-point replaces the running one
CW_HALT = 0x0100

# Statusword bits beyond the state.
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_OP_SPECIFIC_12 = 0x1000        # PP: set-point acknowledge; CSP: following; homing: attained
SW_OP_SPECIFIC_13 = 0x2000        # CSP: following error; homing: homing error


class PowerState(enum.IntEnum):
    """The CiA 402 power states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# (mask, value) of the statusword for each state; the 0x4F masks first, as in CiA 402 table 30.
_STATE_BITS = (
    (0x4F, 0x00, PowerState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, PowerState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, PowerState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, PowerState.SWITCHED_ON),
    (0x6F, 0x27, PowerState.OPERATION_ENABLED),
    (0x6F, 0x07, PowerState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, PowerState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, PowerState.FAULT),
)
_STATE_WORD = {state: value | (0x10 if state in (
    PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE,
    PowerState.FAULT_REACTION_ACTIVE) else 0) for _, value, state in _STATE_BITS}


def decode_statusword(word):
    """The power state of a statusword, or None when the bits match no state."""
    for mask, value, state in _STATE_BITS:
        if word & mask == value:
            return state
    return None


def statusword(state, extra=0):
    """A statusword for ``state`` with the given extra bits (remote is always set)."""
    word = _STATE_WORD[state] | SW_REMOTE | extra
    if state not in (PowerState.QUICK_STOP_ACTIVE, PowerState.FAULT,
                     PowerState.FAULT_REACTION_ACTIVE, PowerState.NOT_READY_TO_SWITCH_ON,
                     PowerState.SWITCH_ON_DISABLED):
        word |= 0x20   # bit 5 "quick stop" is active low: set when no quick stop is requested
    return word


def apply_controlword(state, word, previous_word):
    """Drive side: the power state after receiving controlword ``word`` in ``state``.

    Fault reset acts on the rising edge of bit 7; fault reaction ends in FAULT by itself (the
    caller moves it on).
    """
    if state == PowerState.FAULT:
        if word & CW_FAULT_RESET and not previous_word & CW_FAULT_RESET:
            return PowerState.SWITCH_ON_DISABLED
        return state
    if state in (PowerState.FAULT_REACTION_ACTIVE, PowerState.NOT_READY_TO_SWITCH_ON):
        return state
    disable_voltage = not word & 0x02
    quick_stop = (word & 0x06) == 0x02
    shutdown = (word & 0x87) == 0x06
    switch_on = (word & 0x8F) == 0x07
    enable = (word & 0x8F) == 0x0F
    if state == PowerState.SWITCH_ON_DISABLED:
        return PowerState.READY_TO_SWITCH_ON if shutdown else state
    if disable_voltage:
        return PowerState.SWITCH_ON_DISABLED
    if state == PowerState.QUICK_STOP_ACTIVE:
        return PowerState.OPERATION_ENABLED if enable else state
    if quick_stop:
        return (PowerState.QUICK_STOP_ACTIVE if state == PowerState.OPERATION_ENABLED
                else PowerState.SWITCH_ON_DISABLED)
    if shutdown:
        return PowerState.READY_TO_SWITCH_ON
    if state in (PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON,
                 PowerState.OPERATION_ENABLED):
        # Enable operation and switch on (without enable) each lead to one state from any of
        # the three (a switch-on in SWITCHED_ON, an enable in OPERATION_ENABLED: no change).
        if enable:
            return PowerState.OPERATION_ENABLED
        if switch_on:
            return PowerState.SWITCHED_ON
    return state


def controlword_towards(state, enable):
    """Master side: the controlword that moves a drive in ``state`` one step on.

    Towards operation enabled (``enable``) or towards switch-on-disabled (not ``enable``).
    A drive in FAULT is left alone here: its reset is an explicit recover.
    """
    if not enable:
        return CW_DISABLE_VOLTAGE
    if state in (PowerState.SWITCH_ON_DISABLED, PowerState.NOT_READY_TO_SWITCH_ON):
        return CW_SHUTDOWN
    if state == PowerState.READY_TO_SWITCH_ON:
        return CW_SWITCH_ON
    if state in (PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED,
                 PowerState.QUICK_STOP_ACTIVE):
        return CW_ENABLE_OPERATION
    return CW_DISABLE_VOLTAGE
