"""The drive state machine shared by the CAN driver and the simulator.

DISABLED --enable--> HOLDING --command--> ENABLED --stop / watchdog--> HOLDING
any --fault--> FAULT --recover--> DISABLED; disable from any state but FAULT -> DISABLED.
Each transition returns (success, error_code, message) for the service response.
"""

import enum

from ..error_codes import ErrorCode

# [m] Defaults of the two jump guards (parameters resume_tolerance and max_command_jump of the
# drivers): a holding drive takes up a command stream only where its racks are (the controller
# re-anchors at joint_states, within an encoder count); a following drive refuses a command
# further from its racks than any tracking lag (a second or broken command source).
RESUME_TOLERANCE = 1e-3
MAX_COMMAND_JUMP = 0.02


class DriveState(enum.IntEnum):
    """Values match dsbeam_msgs/DriveStatus STATE_*."""

    DISABLED = 0
    ENABLED = 1
    HOLDING = 2
    FAULT = 3


class DriveStateMachine:
    """Enable, disable, stop, recover, faults and the command watchdog."""

    def __init__(self, watchdog_timeout, resume_tolerance=RESUME_TOLERANCE,
                 max_command_jump=MAX_COMMAND_JUMP):
        self.state = DriveState.DISABLED
        self.message = 'disabled: call enable'
        self.watchdog_timeout = watchdog_timeout
        self.resume_tolerance = resume_tolerance
        self.max_command_jump = max_command_jump
        self.refused_jumps = 0
        self.watchdog_tripped = False
        self.last_command_time = None

    def enable(self):
        """Power the drives; they hold position until the first command."""
        if self.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault (%s): call recover first' % self.message
        if self.state in (DriveState.ENABLED, DriveState.HOLDING):
            return True, ErrorCode.SUCCESS, 'already enabled'
        self._set(DriveState.HOLDING, 'enabled: holding until a command arrives')
        self.last_command_time = None
        return True, ErrorCode.SUCCESS, 'enabled'

    def disable(self):
        """Remove power (the racks hold mechanically)."""
        if self.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault (%s): call recover first' % self.message
        self._set(DriveState.DISABLED, 'disabled: call enable')
        return True, ErrorCode.SUCCESS, 'disabled'

    def stop(self):
        """Hold position; a new command resumes motion."""
        if self.state == DriveState.DISABLED:
            return False, ErrorCode.NOT_ENABLED, 'disabled: nothing to stop'
        if self.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault (%s): call recover first' % self.message
        self._set(DriveState.HOLDING, 'stopped: holding position')
        return True, ErrorCode.SUCCESS, 'stopped: holding position'

    def recover(self):
        """Clear a fault (fault reset); the drives come back disabled."""
        if self.state != DriveState.FAULT:
            return True, ErrorCode.SUCCESS, 'no fault to clear'
        self.watchdog_tripped = False
        self._set(DriveState.DISABLED, 'fault cleared: call enable')
        return True, ErrorCode.SUCCESS, 'fault cleared; drives disabled: call enable'

    def fault(self, reason):
        """Enter FAULT: the caller holds every rack."""
        self._set(DriveState.FAULT, reason)

    def accept_command(self, now, offset=0.0):
        """Whether a valid command may move the racks now; (ok, error_code, reason).

        ``offset`` [m] is the command's largest distance from the racks' present positions.
        """
        if self.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault: command ignored'
        if self.state == DriveState.DISABLED:
            return False, ErrorCode.NOT_ENABLED, 'disabled: command ignored'
        limit = (self.resume_tolerance if self.state == DriveState.HOLDING
                 else self.max_command_jump)
        if not offset <= limit:
            self.refused_jumps += 1
            what = 'resume' if self.state == DriveState.HOLDING else 'follow'
            return False, ErrorCode.OUT_OF_LIMITS, (
                'command %.4g m from the racks refused: to %s, a command must lie within %.4g m '
                'of them (re-anchor at joint_states)' % (offset, what, limit))
        self.last_command_time = now
        if self.state == DriveState.HOLDING:
            self.watchdog_tripped = False
            self._set(DriveState.ENABLED, 'following the rack command stream')
        return True, ErrorCode.SUCCESS, ''

    def check_watchdog(self, now):
        """Trip to HOLDING when commands stop for longer than the timeout; True when it trips."""
        if (self.state == DriveState.ENABLED and self.last_command_time is not None
                and now - self.last_command_time > self.watchdog_timeout):
            self.watchdog_tripped = True
            self._set(DriveState.HOLDING, 'watchdog: no rack command for %.3g s, holding'
                      % (now - self.last_command_time))
            return True
        return False

    @property
    def moving(self):
        """Whether the servos follow commands (otherwise they hold)."""
        return self.state == DriveState.ENABLED

    def _set(self, state, message):
        self.state = state
        self.message = message
