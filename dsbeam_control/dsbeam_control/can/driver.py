"""The rack drive over CAN: the drive state machine of the stack on top of the CANopen master.

Policy, not protocol: which controlword and target each drive gets every cycle, what is a fault,
how enable, disable, stop, recover and homing proceed. The same DriveStateMachine as the
simulator, so both report the same states.

``tick`` and ``command`` run on one thread (the node's cycle callback group). Every operation
(enable, disable, stop, recover, home) is an :class:`Operation` that only ``tick`` advances,
after each SYNC, so all state changes happen on the cycle thread; it finishes with (success,
error_code, message) and calls ``on_done``. A service thread may start one and wait for it with
a timeout; the cycle never waits on a service.
"""

import numpy as np

from ..drive.commands import MAX_INCONSISTENCY, CommandError, RackCommandValidator
from ..drive.state import (
    MAX_COMMAND_JUMP,
    RESUME_TOLERANCE,
    DriveState,
    DriveStateMachine,
    StepGuard,
)
from ..error_codes import ErrorCode
from ..kinematics import RACK_NAMES, KinematicsError, rack_lengths_exact
from . import cia402 as p402
from . import modes
from .master import CanStartupError
from .protocol import SdoAbortError

_ENABLED_STATES = (p402.PowerState.OPERATION_ENABLED,)
_FAULT_STATES = (p402.PowerState.FAULT, p402.PowerState.FAULT_REACTION_ACTIVE)


class Operation:
    """A drive operation carried out over cycles; ``result`` is set when it is ``done``."""

    def __init__(self, name, steps, on_done=None):
        self.name, self._steps, self.on_done = name, steps, on_done
        self.result = None

    @classmethod
    def finished(cls, result, on_done=None):
        """An operation that is over before it starts (refused or nothing to do)."""
        op = cls('refused', iter(()), on_done)
        op._finish(result)
        return op

    @property
    def done(self):
        """Whether the result is there."""
        return self.result is not None

    def advance(self):
        """Run the operation up to its next wait (called by ``CanDrive.tick``)."""
        try:
            next(self._steps)
        except StopIteration as stop:
            self._finish(stop.value)

    def _finish(self, result):
        self.result = result
        if self.on_done is not None:
            self.on_done(result)


class CanDrive:
    """Six rack drives behind the stack's drive interface.

    Parameters
    ----------
    master : CanMaster
        Started (``start_up`` done).
    geometry : ArmGeometry
    scaling : RackScaling
    limits : ndarray (6, 2)
        Software position limits per rack [m].
    watchdog_timeout : float
        Hold when commands stop for this long [s].
    resume_tolerance, max_command_jump, max_inconsistency : float
        The jump guards and the consistency bound of every command [m] (drive/state.py,
        drive/commands.py).
    """

    def __init__(self, master, geometry, scaling, limits, watchdog_timeout,
                 resume_tolerance=RESUME_TOLERANCE, max_command_jump=MAX_COMMAND_JUMP,
                 max_inconsistency=MAX_INCONSISTENCY):
        self.master, self.geometry, self.scaling = master, geometry, scaling
        self.limits = np.asarray(limits, dtype=float)
        self.state = DriveStateMachine(watchdog_timeout, resume_tolerance, max_command_jump,
                                       StepGuard(geometry.rack_max_velocity,
                                                 geometry.rack_max_acceleration))
        self.validate = RackCommandValidator(geometry, max_inconsistency)
        self.operation = None        # the Operation in progress, if any
        self.now = 0.0               # time of the current cycle [s]
        n = len(master.node_ids)
        self.mode = modes.by_code(master.config.mode)
        self.target = master.position.copy()          # counts sent every cycle
        self.commanded = master.position.copy()       # last accepted command [counts]
        self.target_velocity = np.zeros(n)            # with it [counts/s] (CSV's feed-forward)
        self.commanded_velocity = np.zeros(n)
        self.controlword = np.zeros(n, dtype=np.int64)
        self._powered = False        # drives asked to reach operation enabled
        self._reset_cycles = 0       # fault reset: 0x0000 then a rising bit 7
        self._extra_bits = 0         # homing start bit
        self.cycles = 0
        self.refused_commands = 0

    # ----------------------------------------------------------------------------- the cycle
    def tick(self, now):
        """One control cycle: supervise, pick controlwords and targets, send, advance.

        The operation in progress advances after the SYNC. Never raises for a bus or drive
        problem (those are safe stops).
        """
        self.now = now
        m = self.master
        if self.state.state != DriveState.FAULT:
            reason = m.supervise(now)
            if reason is not None:
                self._safe_stop(reason)
        if self.state.check_watchdog(now):
            self._hold()
        for i, ps in enumerate(m.power_states()):
            self.controlword[i] = self._controlword(ps)
        if self.state.state == DriveState.ENABLED:
            self.target[:] = self.commanded
            self.target_velocity[:] = self.commanded_velocity
        else:
            self.target_velocity[:] = 0.0
        try:
            m.send_cycle(self.controlword, self.mode.setpoints(
                self.target, self.target_velocity, m.position, m.config.rate))
        except Exception as exc:   # noqa: BLE001 - any bus failure is a safe stop, not a crash
            if self.state.state != DriveState.FAULT:
                self._safe_stop('CAN bus fault: %s' % (m.bus_error or exc))
        if self._reset_cycles:
            self._reset_cycles -= 1
        self.cycles += 1
        if self.operation is not None and not self.operation.done:
            self.operation.advance()

    def _controlword(self, ps):
        if self._reset_cycles:
            # Fault reset needs a rising edge of bit 7: one cycle without it, then with it.
            return p402.CW_FAULT_RESET if self._reset_cycles == 1 else p402.CW_DISABLE_VOLTAGE
        if self.state.state == DriveState.FAULT:
            # Safe stop: drives still powered brake with the quick-stop ramp and hold there.
            return p402.CW_QUICK_STOP if ps in (p402.PowerState.OPERATION_ENABLED,
                                                p402.PowerState.QUICK_STOP_ACTIVE) else 0
        word = p402.controlword_towards(ps, self._powered)
        if ps != p402.PowerState.OPERATION_ENABLED:
            return word
        if self._extra_bits:
            return word | self._extra_bits
        return word | self.mode.controlword_bits(self.cycles)

    def _hold(self):
        self.target[:] = self.master.position
        self.commanded[:] = self.target
        self.commanded_velocity[:] = 0.0

    def _safe_stop(self, reason):
        self.state.fault(reason)
        self._hold()
        self._powered = False

    # ---------------------------------------------------------------------------- commands
    def command(self, now, names, position, velocity=(), acceleration=(), stamp=0.0):
        """Validate and apply a rack command; (accepted, error_code, reason).

        ``stamp`` [s]: the sender's time of the command (0: none), for the step guard. Raises
        CommandError for a command outside the arm or the software limits: nothing changes then.
        """
        try:
            q, v = self.validate(names, position, velocity, acceleration)
            self._check_limits(q)
            counts = self.scaling.to_counts(q)
            counts_per_second = self.scaling.velocity_to_counts(v) if len(v) else 0.0
        except (CommandError, ValueError) as exc:
            self.refused_commands += 1
            raise CommandError(str(exc)) from None
        offset = float(np.max(np.abs(q - self.scaling.to_metres(self.master.position))))
        # The step guard uses the sender's velocities only when it sent them.
        ok, code, reason = self.state.accept_command(now, offset, q, v if len(velocity) else None,
                                                     stamp)
        if ok:
            self.commanded[:] = counts
            self.commanded_velocity[:] = counts_per_second
        elif code == ErrorCode.OUT_OF_LIMITS:
            self.refused_commands += 1
        return ok, code, reason

    def _check_limits(self, q):
        low, high = self.limits[:, 0], self.limits[:, 1]
        bad = np.flatnonzero((q < low) | (q > high))
        if bad.size:
            i = int(bad[0])
            raise CommandError('%s position %.6g m is outside its software limits [%.6g, %.6g] m'
                               % (RACK_NAMES[i], q[i], low[i], high[i]))

    # -------------------------------------------------------------------------- operations
    def _start(self, name, steps, on_done):
        if self.operation is not None and not self.operation.done:
            return Operation.finished((False, ErrorCode.BUSY, '%s refused: %s is in progress'
                                       % (name, self.operation.name)), on_done)
        self.operation = Operation(name, steps, on_done)
        return self.operation

    def _all(self, states):
        return all(ps in states for ps in self.master.power_states())

    def _describe(self):
        return ', '.join('%s %s' % (RACK_NAMES[i], ps.name.lower() if ps else 'unknown')
                         for i, ps in enumerate(self.master.power_states()))

    def enable(self, timeout=1.0, on_done=None):
        """Bring every drive to operation enabled, holding where it stands (an Operation)."""
        return self._start('enable', self._enable(timeout), on_done)

    def disable(self, timeout=1.0, on_done=None):
        """Remove power from every drive (disable voltage) (an Operation)."""
        return self._start('disable', self._disable(timeout), on_done)

    def recover(self, timeout=2.0, on_done=None):
        """Clear a fault: reopen the bus after a bus fault, reset faulted drives (an Operation).

        The drives come back disabled.
        """
        return self._start('recover', self._recover(timeout), on_done)

    def home(self, length, timeout=1.0, on_done=None):
        """Homing by CiA 402 method 37 with the arm straight at ``length`` [m] (an Operation).

        Each drive's position becomes the counts of that rack's exact length there; then the
        configured mode resumes, holding. Requires the drives enabled and holding (stopped).
        """
        return self._start('home', self._home(length, timeout), on_done)

    def stop(self, on_done=None):
        """Hold every rack where it is; a new command resumes (an Operation of one cycle)."""
        return self._start('stop', self._stop(), on_done)

    def _stop(self):
        yield from ()       # a generator like the other operations: it runs in the cycle
        result = self.state.stop()
        if result[0]:
            self._hold()
        return result

    def _enable(self, timeout):
        if self.state.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault (%s): call recover first' % self.state.message
        if self.state.state in (DriveState.ENABLED, DriveState.HOLDING):
            return True, ErrorCode.SUCCESS, 'already enabled'
        self._hold()
        self._powered = True
        deadline = self.now + timeout
        while not self._all(_ENABLED_STATES):
            if self.state.state == DriveState.FAULT:
                return False, ErrorCode.FAULT, 'fault while enabling: %s' % self.state.message
            if self.now > deadline:
                self._powered = False
                return False, ErrorCode.TIMEOUT, (
                    'drives did not reach operation enabled within %.3g s: %s'
                    % (timeout, self._describe()))
            yield
        self._hold()
        return self.state.enable()

    def _disable(self, timeout):
        if self.state.state == DriveState.FAULT:
            return False, ErrorCode.FAULT, 'in fault (%s): call recover first' % self.state.message
        self._hold()
        self._powered = False
        deadline = self.now + timeout
        while any(ps in _ENABLED_STATES for ps in self.master.power_states()):
            if self.now > deadline:
                return False, ErrorCode.TIMEOUT, 'drives still powered after %.3g s: %s' % (
                    timeout, self._describe())
            yield
        return self.state.disable()

    def _recover(self, timeout):
        if self.state.state != DriveState.FAULT:
            return True, ErrorCode.SUCCESS, 'no fault to clear'
        m = self.master
        restart = m.reopen if m.bus_error is not None else (
            m.start_up if m.needs_start_up() else None)
        if restart is not None:
            # A bus fault, or drives that left OPERATIONAL (restarted, or they lost the master
            # and went pre-operational): configure them all again (blocking, bounded by the
            # SDO and boot-up timeouts).
            try:
                restart()
            except (CanStartupError, SdoAbortError) as exc:
                return False, ErrorCode.FAULT, '%s but the drives did not come up: %s' % (
                    'bus reopened' if restart == m.reopen else 'drives restarted', exc)
            yield   # the first SYNC after the restart
        self._reset_cycles = 2
        deadline = self.now + timeout
        while self._reset_cycles or any(ps in _FAULT_STATES or ps is None
                                        for ps in self.master.power_states()):
            if self.now > deadline:
                return False, ErrorCode.FAULT, 'fault remains after reset: %s' % self._describe()
            yield
        reason = self.master.supervise(self.now)
        if reason is not None:
            return False, ErrorCode.FAULT, 'fault remains after reset: %s' % reason
        self.master.error_code[:] = 0
        self._hold()
        return self.state.recover()

    def _home(self, length, timeout):
        if self.state.state != DriveState.HOLDING:
            return False, ErrorCode.NOT_ENABLED, (
                'homing needs the drives enabled and holding (state %s): enable, and stop any '
                'motion' % self.state.state.name.lower())
        try:
            q_home = rack_lengths_exact(self.geometry, [length, 0.0, 0.0, 0.0, 0.0])
            home_counts = self.scaling.to_counts(q_home)
        except (KinematicsError, ValueError) as exc:
            return False, ErrorCode.OUT_OF_LIMITS, 'home length refused: %s' % exc
        m = self.master
        try:
            for i, nid in enumerate(m.node_ids):     # blocking SDO, bounded by sdo_timeout
                m.sdo_write(nid, p402.MODES_OF_OPERATION, p402.MODE_HOMING)
                m.sdo_write(nid, p402.HOMING_METHOD, p402.HOMING_CURRENT_POSITION)
                m.sdo_write(nid, p402.HOME_OFFSET, int(home_counts[i]))
            self._extra_bits = p402.CW_NEW_SETPOINT
            deadline = self.now + timeout
            while not (all(int(w) & p402.SW_OP_SPECIFIC_12 for w in m.statusword)
                       and np.array_equal(m.position, home_counts)):
                if self.now > deadline or self.state.state == DriveState.FAULT:
                    self._extra_bits = 0
                    if self.state.state != DriveState.FAULT:
                        self._safe_stop('homing did not complete within %.3g s: %s'
                                        % (timeout, self._describe()))
                    return False, ErrorCode.TIMEOUT, self.state.message
                yield
            self._extra_bits = 0
            for nid in m.node_ids:
                m.sdo_write(nid, p402.MODES_OF_OPERATION, m.config.mode)
        except (CanStartupError, SdoAbortError) as exc:
            self._extra_bits = 0
            self._safe_stop('homing failed: %s' % exc)
            return False, ErrorCode.FAULT, self.state.message
        self._hold()
        return True, ErrorCode.SUCCESS, 'homed: straight at L = %.6g m' % length

    # ------------------------------------------------------------------------------ feedback
    def feedback(self):
        """(positions [m] (6,), velocities [m/s] (6,)) from the last TPDOs."""
        return (self.scaling.to_metres(self.master.position),
                self.scaling.velocity_to_metres(self.master.velocity))

    def rack_states(self):
        """Per-rack DriveStatus state from the CiA 402 power states (a lost drive: FAULT)."""
        out = []
        lost = set(self.master.lost_drives())
        for nid, ps in zip(self.master.node_ids, self.master.power_states(), strict=True):
            if ps in _FAULT_STATES or ps is None or nid in lost:
                out.append(int(DriveState.FAULT))
            elif ps == p402.PowerState.OPERATION_ENABLED:
                out.append(int(DriveState.ENABLED if self.state.state == DriveState.ENABLED
                               else DriveState.HOLDING))
            elif ps == p402.PowerState.QUICK_STOP_ACTIVE:
                out.append(int(DriveState.HOLDING))
            else:
                out.append(int(DriveState.DISABLED))
        return out
