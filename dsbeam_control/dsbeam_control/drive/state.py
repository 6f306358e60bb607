"""The drive state machine shared by the CAN driver and the simulator.

DISABLED --enable--> HOLDING --command--> ENABLED --stop / watchdog--> HOLDING
any --fault--> FAULT --recover--> DISABLED; disable from any state but FAULT -> DISABLED.
Each transition returns (success, error_code, message) for the service response.
"""

import enum

import numpy as np

from ..error_codes import ErrorCode

# [m] Defaults of the two jump guards (parameters resume_tolerance and max_command_jump of the
# drivers): a holding drive takes up a command stream only where its racks are (the controller
# re-anchors at joint_states, within an encoder count); a following drive refuses a command
# further from its racks than any tracking lag (a second or broken command source).
RESUME_TOLERANCE = 1e-3
MAX_COMMAND_JUMP = 0.02
# The step guard: a following drive takes a command only as far from its previous one as its
# speed and acceleration limits allow in the time between them, with this much slack (the
# limits are the arm's; the drives themselves allow 20 % more) and a floor of about one encoder
# count. Time between commands is the stamps' difference (the stream's own time steps: a burst
# of queued commands is not a jump) but never more than their arrival's plus STAMP_SLACK.
STEP_SLACK = 0.25
STEP_FLOOR = 1e-5          # [m]
STAMP_SLACK = 0.25         # [s]


class DriveState(enum.IntEnum):
    """Values match dsbeam_msgs/DriveStatus STATE_*."""

    DISABLED = 0
    ENABLED = 1
    HOLDING = 2
    FAULT = 3


class StepGuard:
    """Refuse a command step the drive could not have moved since its previous command.

    Parameters
    ----------
    max_speed : float
        Rack speed limit [m/s].
    max_acceleration : float
        Rack acceleration limit [m/s^2].
    """

    def __init__(self, max_speed, max_acceleration):
        self.max_speed, self.max_acceleration = float(max_speed), float(max_acceleration)
        self.previous = None        # (positions, velocities or None, stamp, arrival)
        self.refused = 0

    def reset(self):
        """Forget the previous command (the drive holds: the next one resumes)."""
        self.previous = None

    def refusal(self, positions, velocities, stamp, now):
        """'' if the step from the previous command is possible, else why not (and counted)."""
        if self.previous is None:
            return ''
        q0, v0, stamp0, arrival0 = self.previous
        dt = now - arrival0
        if stamp and stamp0:
            if stamp <= stamp0:
                self.refused += 1
                return ('command stamped %.6f s, not after the previous one (%.6f s): a second '
                        'source or a replayed command' % (stamp, stamp0))
            dt = min(stamp - stamp0, dt + STAMP_SLACK)
        dt = max(dt, 0.0)
        step = np.abs(np.asarray(positions, dtype=float) - q0)
        if v0 is None:       # no sender velocity: the speed limit alone, one figure for all
            allowed = min(self.max_speed * dt, self.max_speed * dt
                          + 0.5 * self.max_acceleration * dt ** 2) * (1 + STEP_SLACK) + STEP_FLOOR
            if float(step.max()) <= allowed:
                return ''
            allowed = np.full(step.shape, allowed)
        else:
            reach = np.minimum(self.max_speed * dt,
                               np.abs(v0) * dt + 0.5 * self.max_acceleration * dt ** 2)
            allowed = reach * (1 + STEP_SLACK) + STEP_FLOOR
            if (step <= allowed).all():
                return ''
        over = np.flatnonzero(step > allowed)
        if over.size == 0:       # (not finite: the field check refuses such commands first)
            return ''
        i = int(over[np.argmax(step[over] - allowed[over])])
        self.refused += 1
        return ('command step %.4g m on rack %d refused: its limits allow %.4g m in the %.4g s '
                'since the previous command' % (step[i], i, allowed[i], dt))

    def accepted(self, positions, velocities, stamp, now):
        """Remember the command just accepted."""
        v = np.asarray(velocities, dtype=float) if velocities is not None and len(
            velocities) else None
        self.previous = (np.asarray(positions, dtype=float).copy(), v, stamp, now)


class DriveStateMachine:
    """Enable, disable, stop, recover, faults, the command watchdog and the step guard."""

    def __init__(self, watchdog_timeout, resume_tolerance=RESUME_TOLERANCE,
                 max_command_jump=MAX_COMMAND_JUMP, step_guard=None):
        self.state = DriveState.DISABLED
        self.message = 'disabled: call enable'
        self.watchdog_timeout = watchdog_timeout
        self.resume_tolerance = resume_tolerance
        self.max_command_jump = max_command_jump
        self.refused_jumps = 0
        self.step_guard = step_guard       # a StepGuard, or None: no step guard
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

    def accept_command(self, now, offset=0.0, positions=None, velocities=None, stamp=0.0):
        """Whether a valid command may move the racks now; (ok, error_code, reason).

        ``offset`` [m] is the command's largest distance from the racks' present positions.
        With ``positions`` (6,) [m] (and ``velocities`` [m/s], the sender's ``stamp`` [s]),
        a following drive also refuses a step its limits do not allow (the step guard).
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
        guard = self.step_guard if positions is not None else None
        if guard is not None:
            if self.state == DriveState.HOLDING:
                guard.reset()               # resuming: the resume tolerance applies
            reason = guard.refusal(positions, velocities, stamp, now)
            if reason:
                return False, ErrorCode.OUT_OF_LIMITS, reason
            guard.accepted(positions, velocities, stamp, now)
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
