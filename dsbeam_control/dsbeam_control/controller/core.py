"""Controller core: task-space goals to a smooth, consistent rack command stream (no ROS).

Each control cycle Ruckig (online, six rack DoF, phase-synchronised, the rack limits scaled by
the goal's speed) advances the rack set-point from the last commanded state, so a new goal
preempts and blends with position, velocity and acceleration continuous, and stop brakes to
rest within the jerk limit (Ruckig's velocity interface, target velocity zero). A cycle
advances the trajectory by the time since the previous cycle (up to ``MAX_ADVANCE_PERIODS``),
so a motion takes its planned time whatever rate the loop achieves.

Interpolation strategies:

- ``task`` (default): every cycle the Ruckig rack set-point is mapped to the configuration by
  rack-space least squares and back through the exact rack map, so the command is always a
  consistent rack set (the sixth condition holds); velocity and acceleration are projected off
  the consistency direction.
- ``rack``: the straight-line Ruckig rack path as it is. It breaks the sixth condition at
  second order in the move; the benchmark measures by how much.

Ruckig Community enforces no position limits, so every goal's whole path is checked against the
arm's limits (configurations sampled along the planned trajectory) before any motion.
"""

import dataclasses
import enum
import math

import numpy as np
import ruckig

from ..error_codes import ErrorCode, code_for
from ..kinematics import (
    ConfigurationError,
    KinematicsError,
    configuration_from_racks,
    make_tier,
    rack_lengths_exact,
    solve_ik,
)
from ..kinematics.configuration import as_config_vector, check_configuration, configuration_problem
from ..kinematics.estimation import inverse_and_direction
from ..kinematics.ik import start_table, validate_target
from ..kinematics.racks import DEFAULT_NODES, ExactRacksFloats, exact_jacobian

# dsbeam_msgs/DriveStatus states.
DRIVE_DISABLED, DRIVE_ENABLED, DRIVE_HOLDING, DRIVE_FAULT = 0, 1, 2, 3
STRATEGIES = ('task', 'rack')
_PATH_SAMPLES = 24
TRACKING_GRACE = 0.05   # [s] a tracking error must persist this long to abort
LATE_CYCLE = 0.1        # [s] a cycle this long after the previous one judges no timeout
# A cycle advances the trajectory by the time since the previous one, so that a motion keeps
# its planned timing when cycles come late (a loop that achieves 700 Hz of 1 kHz); at most by
# this many periods, so that after a stall of the process the set-point never leaps ahead of
# the drives (the motion slows instead): a command moves a rack at most this many periods at
# the velocity limit.
MAX_ADVANCE_PERIODS = 3.0
_JACOBIAN_REFRESH = 10  # cycles between Jacobian refreshes of the consistency projection
# The task strategy bends the Ruckig rack path onto the consistent rack sets; that projection
# adds a little velocity, acceleration and jerk, so it plans inside the limits by these factors
# (velocity, acceleration, jerk). The sim-in-the-loop tests check the stream against the limits.
TASK_MARGINS = (0.97, 0.9, 0.7)


class Mode(enum.Enum):
    """What the controller is doing."""

    WAITING = 'waiting for joint_states'
    HOLDING = 'holding'
    MOVING = 'moving'
    STOPPING = 'stopping'
    FEEDBACK_LOST = 'feedback lost: holding'
    DRIVES_OFF = 'drives not ready: following the measured racks'
    SOURCE_CONFLICT = 'two sources on one topic: holding the last command'


@dataclasses.dataclass(frozen=True)
class GoalBounds:
    """What a goal may ask for: the longest motion [s] and the slowest speed scaling [1].

    Ruckig plans any finite duration and scaling, but a 9000 s move or a 1e-4 scaling is a typo,
    not an intent; and far outside these Ruckig itself fails (error codes, not motion).
    """

    max_duration: float = 600.0
    min_speed_scaling: float = 0.01


@dataclasses.dataclass(frozen=True)
class Limits:
    """Rack limits [m/s, m/s^2, m/s^3]."""

    velocity: float
    acceleration: float
    jerk: float


@dataclasses.dataclass(frozen=True)
class Outcome:
    """The answer to a goal or command: success, error code, message and what was planned."""

    success: bool
    error_code: int
    message: str
    target: np.ndarray = None          # configuration (5,)
    rack_target: np.ndarray = None     # (6,)
    duration: float = 0.0              # planned motion time [s]


class ControllerCore:
    """Goals in, one rack command per ``step``; see the module docstring."""

    def __init__(self, geometry, rate, limits, strategy='task', ik_tier='exact_3d',
                 tracking_tolerance=2e-3, feedback_timeout=0.25, bounds=GoalBounds(),
                 drive_status_timeout=1.0):
        if strategy not in STRATEGIES:
            raise ValueError('interpolation must be one of %s, got %r' % (STRATEGIES, strategy))
        self.bounds = bounds
        self.drive_status_timeout = drive_status_timeout
        self._drive = None            # (state, watchdog_tripped, message, time) of the drives
        self.geometry = geometry
        self.dt = 1.0 / rate
        self.limits = limits
        self.strategy = strategy
        self.ik_tier = ik_tier
        self.tracking_tolerance = tracking_tolerance
        self.feedback_timeout = feedback_timeout
        self.mode = Mode.WAITING
        self.message = Mode.WAITING.value
        self._otg = ruckig.Ruckig(6, self.dt)
        self._inp = ruckig.InputParameter(6)
        self._out = ruckig.OutputParameter(6)
        self._inp.synchronization = ruckig.Synchronization.Phase
        self._planner = ruckig.Ruckig(6, self.dt)        # goals are planned offline on these
        self._plan_inp = ruckig.InputParameter(6)
        self._plan_inp.synchronization = ruckig.Synchronization.Phase
        self.command_position = None
        self.command_velocity = np.zeros(6)
        self.command_acceleration = np.zeros(6)
        self.config = None
        self.measured = None
        self.goal = None
        self.abort_reason = ''
        self._measured_time = None
        self._projector = None
        self._projector_age = 0
        self._config_racks = (None, None)   # (config, its racks) of the last projection
        # The exact rack map in float arithmetic, as the simulator's stream evaluates it.
        self._racks = ExactRacksFloats(geometry, DEFAULT_NODES)
        self._tracking_since = None
        self._tracked_time = None     # receive time of the measurement last judged
        self._last_cycle = None
        # Time [s] the latest motion fell behind its plan: late cycles advance it by at most
        # MAX_ADVANCE_PERIODS, so a loop that cannot keep its rate slows the motion by this.
        self.motion_time_lost = 0.0
        # Why a topic of this controller has two live sources (its feedback or its command
        # stream), or None: set by the node from drive/sources.py.
        self.source_conflict = None

    # --------------------------------------------------------------------------------- feedback
    def on_feedback(self, racks, now):
        """Take a joint_states measurement (six rack positions [m]) at time ``now`` [s]."""
        self.measured = np.asarray(racks, dtype=float)
        self._measured_time = now
        if self.mode in (Mode.WAITING, Mode.FEEDBACK_LOST) and self.source_conflict is None:
            # Start (or resume) from the measurement, at rest.
            self._set_state(self.measured, np.zeros(6), np.zeros(6))
            self.mode, self.message = Mode.HOLDING, 'holding at the measured racks'
            problem = self.drive_problem(now)
            if problem is not None:
                self.mode, self.message = Mode.DRIVES_OFF, problem[1]

    # ----------------------------------------------------------------------------- the drives
    @property
    def drive_status(self):
        """The last drive status (state, watchdog_tripped, message, receive time), or None."""
        return self._drive

    def on_drive_status(self, state, watchdog_tripped, message, now):
        """Take a DriveStatus (state as DRIVE_*, watchdog flag, reason) received at ``now``."""
        self._drive = (int(state), bool(watchdog_tripped), str(message), now)

    def drive_problem(self, now):
        """Why the drives cannot follow a motion now, as (error_code, message), or None."""
        not_enabled = ErrorCode.NOT_ENABLED
        if self._drive is None:
            return not_enabled, ('no drive status yet on drive_status: start sim_node or '
                                 'can_driver, then call enable')
        state, tripped, message, stamp = self._drive
        if now - stamp > self.drive_status_timeout:
            return not_enabled, ('no drive status for %.3g s (the driver is gone?): holding; '
                                 'restart it, then call enable' % (now - stamp))
        if state == DRIVE_FAULT:
            return (ErrorCode.FAULT,
                    'the drives are in fault (%s): call recover, then enable' % message)
        if state == DRIVE_DISABLED:
            return not_enabled, 'the drives are disabled (%s): call enable first' % message
        if tripped:
            return not_enabled, ('the drives\' watchdog tripped (%s): re-anchoring at the '
                                 'measured racks, send the goal again' % message)
        if state not in (DRIVE_ENABLED, DRIVE_HOLDING):
            return not_enabled, 'unknown drive state %d (%s)' % (state, message)
        return None

    def _set_state(self, q, v, a):
        self.command_position = np.array(q, dtype=float)
        self.command_velocity = np.array(v, dtype=float)
        self.command_acceleration = np.array(a, dtype=float)
        self._inp.current_position = self.command_position.tolist()
        self._inp.current_velocity = self.command_velocity.tolist()
        self._inp.current_acceleration = self.command_acceleration.tolist()
        try:
            self.config = configuration_from_racks(self.geometry, self.command_position,
                                                   validate=False).x
        except KinematicsError:
            self.config = None

    # ------------------------------------------------------------------------------------ goals
    def refusal(self, now):
        """Why no goal can start now (an Outcome), or None: feedback first, then the drives."""
        if self.source_conflict is not None:
            return Outcome(False, ErrorCode.FEEDBACK_LOST, 'goal refused: %s'
                           % self.source_conflict)
        if self.mode in (Mode.WAITING, Mode.FEEDBACK_LOST, Mode.SOURCE_CONFLICT):
            return Outcome(False, ErrorCode.FEEDBACK_LOST, 'no rack feedback (%s): not moving'
                           % self.message)
        problem = self.drive_problem(now)
        if problem is not None:
            return Outcome(False, problem[0], 'goal refused: %s' % problem[1])
        if self.mode == Mode.DRIVES_OFF:
            self._reanchor()
        return None

    def check_timing(self, speed_scaling, duration):
        """Validate a goal's speed scaling and duration; return the scaling or an Outcome."""
        scaling = _check_scaling(speed_scaling, self.bounds.min_speed_scaling)
        if isinstance(scaling, Outcome):
            return scaling
        if not (isinstance(duration, (int, float)) and math.isfinite(duration)
                and 0 <= duration <= self.bounds.max_duration):
            return Outcome(False, ErrorCode.INVALID_INPUT,
                           'duration must be in [0, %g] s (0: as fast as '
                           'the limits allow; max_duration bounds it), got %r'
                           % (self.bounds.max_duration, duration))
        return scaling

    def _timing_then_drives(self, speed_scaling, duration, now):
        """The goal's speed scaling, or the Outcome refusing its timing or the drives' state."""
        scaling = self.check_timing(speed_scaling, duration)
        if isinstance(scaling, Outcome):
            return scaling
        refused = self.refusal(self._measured_time if now is None else now)
        return scaling if refused is None else refused

    def move_to_configuration(self, x, speed_scaling=1.0, duration=0.0, now=None):
        """Plan a move to configuration ``x``; nothing moves unless the whole path is valid.

        ``now`` [s] (the feedback clock) is when the drives' status is judged; None: the time
        of the last feedback. What is wrong with the goal itself is said first, then whether the
        arm can move now. The three steps are public so that a node can run the middle one, the
        slow one (8 ms), away from its control loop: :meth:`prepare`, :func:`path_problem`,
        :meth:`start`.
        """
        plan = self.prepare(x, speed_scaling, duration, now)
        if isinstance(plan, Outcome):
            return plan
        return self.start(plan, path_problem(self.geometry, plan.samples, plan.times,
                                             plan.guess))

    def prepare(self, x, speed_scaling=1.0, duration=0.0, now=None):
        """The checks and the Ruckig plan of a configuration goal: a Plan, or the refusal."""
        try:
            x = as_config_vector(x)
            check_configuration(self.geometry, x)
        except KinematicsError as exc:
            return Outcome(False, code_for(exc), 'goal refused: %s' % exc)
        scaling = self._timing_then_drives(speed_scaling, duration, now)
        if isinstance(scaling, Outcome):
            return scaling
        target = rack_lengths_exact(self.geometry, x)
        return self._trajectory(x, target, scaling, float(duration))

    def start(self, plan, problem):
        """Start a prepared plan whose path check said ``problem`` ('' when it is clear).

        The check holds for the state the plan started from; when the command state moved
        since (a goal that preempts a motion), the plan is made again from the present state
        and its path checked here.
        """
        if problem:
            return Outcome(False, ErrorCode.OUT_OF_LIMITS, 'goal refused: the path %s' % problem)
        if not self._state_is(plan.state):
            again = self._trajectory(plan.x, plan.target, plan.scaling, plan.duration)
            if isinstance(again, Outcome):
                return again
            problem = path_problem(self.geometry, again.samples, again.times, again.guess)
            if problem:
                return Outcome(False, ErrorCode.OUT_OF_LIMITS,
                               'goal refused: the path %s' % problem)
            plan = again
        self._set_target(plan)
        self._otg.reset()
        self.goal = (plan.x, plan.target, plan.duration_planned)
        self.abort_reason = ''
        self.motion_time_lost = 0.0
        self.mode, self.message = Mode.MOVING, 'moving to the goal'
        return Outcome(True, ErrorCode.SUCCESS,
                       'moving: %.3g s planned' % plan.duration_planned, plan.x, plan.target,
                       plan.duration_planned)

    def move_to_tip(self, position, direction, speed_scaling=1.0, duration=0.0, now=None):
        """Inverse kinematics (warm start from the current configuration), then plan.

        The three steps are public so that a node can run the middle one, the slow one, away
        from its control loop: :meth:`check_tip_goal`, :meth:`solve_tip`, :meth:`plan_tip`.
        """
        refused = self.check_tip_goal(position, direction, speed_scaling, duration, now)
        if refused is not None:
            return refused
        return self.plan_tip(self.solve_tip(position, direction, self.config),
                             speed_scaling, duration, now)

    def check_tip_goal(self, position, direction, speed_scaling, duration, now):
        """The cheap checks of a tip goal: the refusing Outcome, or None."""
        try:
            validate_target(position, direction)
        except KinematicsError as exc:
            return Outcome(False, ErrorCode.INVALID_INPUT, 'tip target refused: %s' % exc)
        refused = self._timing_then_drives(speed_scaling, duration, now)
        return refused if isinstance(refused, Outcome) else None

    def solve_tip(self, position, direction, seed):
        """Inverse kinematics of a tip goal from ``seed`` (see :func:`solve_tip_goal`)."""
        return solve_tip_goal(self.geometry, self.ik_tier, position, direction, seed)

    def plan_tip(self, result, speed_scaling, duration, now):
        """Plan the move to a solved tip goal (the IKResult or Outcome of :meth:`solve_tip`)."""
        x = tip_goal_configuration(result)
        if isinstance(x, Outcome):
            return x
        return self.move_to_configuration(x, speed_scaling, duration, now)

    def _set_target(self, plan, inp=None):
        """Aim ``inp`` (the live input) at the plan's goal with its limits."""
        inp = self._inp if inp is None else inp
        inp.control_interface = ruckig.ControlInterface.Position
        inp.target_position = plan.target.tolist()
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        velocity, acceleration, jerk = self.planning_limits(plan.scaling)
        inp.max_velocity = [velocity] * 6
        inp.max_acceleration = [acceleration] * 6
        inp.max_jerk = [jerk] * 6
        inp.minimum_duration = plan.duration if plan.duration > 0 else None

    def _live_state(self):
        """The state online Ruckig continues from: (position, velocity, acceleration) lists."""
        inp = self._inp
        return (list(inp.current_position), list(inp.current_velocity),
                list(inp.current_acceleration))

    def _state_is(self, state):
        return self._live_state() == state

    def _trajectory(self, x, target, scaling, duration):
        """The Ruckig plan from the present state, and its path samples: a Plan.

        Planned on an input of its own: the live one keeps the running motion until
        :meth:`start` (a goal refused meanwhile must not redirect it).
        """
        plan = Plan(x, target, scaling, duration, self._live_state())
        inp = self._plan_inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = plan.state
        self._set_target(plan, inp)
        trajectory = ruckig.Trajectory(6)
        try:
            result = self._planner.calculate(inp, trajectory)
        except (ValueError, RuntimeError) as exc:
            # Ruckig reports some input errors as codes its Python enum does not know.
            return Outcome(False, ErrorCode.INVALID_INPUT,
                           'no trajectory to the goal (Ruckig: %s)' % exc)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            return Outcome(False, ErrorCode.INVALID_INPUT, 'no trajectory to the goal (Ruckig %s)'
                           % result.name)
        if duration > 0 and trajectory.duration > duration * (1 + 1e-6):
            return Outcome(False, ErrorCode.OUT_OF_LIMITS,
                           'duration %.3g s is shorter than the rack '
                           'limits allow (%.3g s at speed scaling %g)'
                           % (duration, trajectory.duration, scaling))
        plan.duration_planned = trajectory.duration
        plan.times = np.linspace(0.0, trajectory.duration, _PATH_SAMPLES)
        plan.samples = np.array([trajectory.at_time(t)[0] for t in plan.times])
        plan.guess = self.config
        return plan

    def planning_limits(self, scaling):
        """Rack (velocity, acceleration, jerk) limits a motion is planned with at ``scaling``.

        The rack limits times the speed scaling, inside the task strategy's margins: every plan
        (goals, trajectory segments and their pre-checks) uses these, so a pre-check never
        passes what the plan then refuses.
        """
        mv, ma, mj = TASK_MARGINS if self.strategy == 'task' else (1.0, 1.0, 1.0)
        lim = self.limits
        return lim.velocity * scaling * mv, lim.acceleration * scaling * ma, (
            lim.jerk * scaling * mj)

    def stop(self):
        """Brake to rest within the jerk limit, then hold."""
        if self.mode in (Mode.WAITING, Mode.FEEDBACK_LOST, Mode.SOURCE_CONFLICT):
            return Outcome(False, ErrorCode.FEEDBACK_LOST, 'no trusted rack feedback (%s): '
                           'already holding' % self.message)
        if self.mode == Mode.DRIVES_OFF:
            return Outcome(True, ErrorCode.SUCCESS,
                           'the drives are not ready: holding at the measured racks')
        if self.mode == Mode.HOLDING:
            return Outcome(True, ErrorCode.SUCCESS, 'already holding')
        self._brake('stopped by request')
        return Outcome(True, ErrorCode.SUCCESS, 'stopping: braking to rest within the jerk limit')

    def _check_tracking(self):
        """Brake on a tracking error that persists over TRACKING_GRACE of fresh measurements.

        Judged only on a measurement that came since the last check: while the feedback pauses
        (the drive's process starved on a loaded machine), the last measurement ages against a
        command that moves on, which says nothing about the drive; feedback missing for
        ``feedback_timeout`` holds instead. A drive that stalls still reports, and is caught.
        """
        if self._measured_time == self._tracked_time:
            return
        self._tracked_time = self._measured_time
        error = np.max(np.abs(self.measured - self.command_position))
        if error <= self.tracking_tolerance or self.mode != Mode.MOVING:
            self._tracking_since = None
        elif self._tracking_since is None:
            self._tracking_since = self._measured_time
        elif self._measured_time - self._tracking_since >= TRACKING_GRACE:
            # Persistent, not one late sample (a scheduling hiccup of the drive's process).
            self.abort_reason = ('tracking error %.3g m exceeds the tolerance %.3g m for %.3g s:'
                                 ' aborted' % (error, self.tracking_tolerance, TRACKING_GRACE))
            self._brake(self.abort_reason)

    def _brake(self, reason):
        inp = self._inp
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.target_velocity = [0.0] * 6
        inp.target_acceleration = [0.0] * 6
        mv, ma, mj = TASK_MARGINS if self.strategy == 'task' else (1.0, 1.0, 1.0)
        inp.max_acceleration = [self.limits.acceleration * ma] * 6
        inp.max_jerk = [self.limits.jerk * mj] * 6
        inp.minimum_duration = None
        self._otg.reset()
        self.mode, self.message = Mode.STOPPING, reason
        self.goal = None

    # ------------------------------------------------------------------------------------ cycle
    def step(self, now):
        """One control cycle: the rack command (q, v, a) to send, or None when waiting."""
        if self.mode == Mode.WAITING:
            return None
        if self.source_conflict is not None:
            return self._hold_in_conflict()
        if self.mode == Mode.SOURCE_CONFLICT:
            # One source again: start over from its next measurement, as after lost feedback.
            self.mode, self.message = Mode.FEEDBACK_LOST, (
                'the second source is gone: resuming at the next joint_states')
        # A cycle that comes late (this process was not running, on a loaded machine) judges
        # no timeout: the gap is this process's own stall, not the feedback's; the next cycle
        # judges them.
        elapsed = self.dt if self._last_cycle is None else now - self._last_cycle
        self._last_cycle = now
        self._otg.delta_time = min(max(elapsed, 0.0), MAX_ADVANCE_PERIODS * self.dt)
        if elapsed > self._otg.delta_time and self.mode in (Mode.MOVING, Mode.STOPPING):
            self.motion_time_lost += elapsed - self._otg.delta_time
        if elapsed > LATE_CYCLE and self.mode not in (Mode.FEEDBACK_LOST, Mode.DRIVES_OFF):
            return self._advance()
        if self.mode != Mode.FEEDBACK_LOST and (
                self._measured_time is None or now - self._measured_time > self.feedback_timeout):
            self.mode, self.message = Mode.FEEDBACK_LOST, (
                'no joint_states for %.3g s: holding the last command' % (
                    now - (self._measured_time or now)))
            self.goal = None
            self.command_velocity[:] = 0.0
            self.command_acceleration[:] = 0.0
        if self.mode != Mode.FEEDBACK_LOST:
            problem = self.drive_problem(now)
            if problem is not None:
                return self._follow_measured(problem[1])
            if self.mode == Mode.DRIVES_OFF:
                self._reanchor()
        self._check_tracking()
        return self._advance()

    def _advance(self):
        """The next set-point: held, or ``delta_time`` further along the trajectory."""
        if self.mode in (Mode.HOLDING, Mode.FEEDBACK_LOST):
            return self.command_position, self.command_velocity, self.command_acceleration
        try:
            result = self._otg.update(self._inp, self._out)
        except (ValueError, RuntimeError):
            result = ruckig.Result.Error   # a code the Python enum does not know
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            self._brake('Ruckig failed during the motion (%s): braking' % result.name)
            return self.command_position, self.command_velocity, self.command_acceleration
        q = np.array(self._out.new_position)
        v = np.array(self._out.new_velocity)
        a = np.array(self._out.new_acceleration)
        self._out.pass_to_input(self._inp)
        if self.strategy == 'task':
            q, v, a = self.project_consistent(q, v, a)
        self.command_position, self.command_velocity, self.command_acceleration = q, v, a
        if result == ruckig.Result.Finished:
            if self.mode == Mode.MOVING:
                self.message = 'goal reached (command), holding'
            self.mode = Mode.HOLDING
            self.goal = None
            self.command_velocity = np.zeros(6)
            self.command_acceleration = np.zeros(6)
        return self.command_position, self.command_velocity, self.command_acceleration

    def _hold_in_conflict(self):
        """Two live sources: abort any goal, hold the last command (trust no feedback)."""
        if self.mode in (Mode.MOVING, Mode.STOPPING):
            self.abort_reason = 'motion aborted: %s' % self.source_conflict
        self.goal = None
        self.mode, self.message = Mode.SOURCE_CONFLICT, self.source_conflict
        self.command_velocity = np.zeros(6)
        self.command_acceleration = np.zeros(6)
        return self.command_position, self.command_velocity, self.command_acceleration

    def _reanchor(self):
        """The drives are ready again: start from where the racks are, at rest."""
        self._set_state(self.measured, np.zeros(6), np.zeros(6))
        self.mode, self.message = Mode.HOLDING, 'drives ready: holding at the measured racks'

    def _follow_measured(self, reason):
        """While the drives cannot follow: abort any goal, command the measured racks."""
        if self.mode in (Mode.MOVING, Mode.STOPPING):
            self.abort_reason = 'motion aborted: %s' % reason
        self.goal = None
        self.mode, self.message = Mode.DRIVES_OFF, reason
        self.command_position = self.measured.copy()
        self.command_velocity = np.zeros(6)
        self.command_acceleration = np.zeros(6)
        return self.command_position, self.command_velocity, self.command_acceleration

    def project_consistent(self, q, v, a):
        """Map a rack set-point onto the consistent rack sets through the exact rack map.

        Two chord steps of rack-space least squares from the last configuration, with the
        Jacobian's pseudo-inverse refreshed every ``_JACOBIAN_REFRESH`` cycles; the command is
        the exact rack set of the result, so it is consistent however small the steps were.
        """
        x = self.config
        if x is None:
            return q, v, a
        if self._projector is None or self._projector_age >= _JACOBIAN_REFRESH:
            jac = exact_jacobian(self.geometry, x)
            self._projector = inverse_and_direction(jac)
            self._projector_age = 0
        self._projector_age += 1
        pinv, n = self._projector
        # The racks of the last configuration are the last command's: kept, not evaluated
        # again (one rack evaluation less per cycle; the identity says whether they are its).
        config, racks = self._config_racks
        if config is not x:
            racks = self._racks(x)
        # Two chord steps: one left an error (the Jacobian is up to _JACOBIAN_REFRESH cycles
        # old) that the next cycle made up; after a late cycle (3 periods of motion) followed
        # by a short one, that was a step up to 5 % over the velocity limit of its own time
        # (test_every_command_step_is_within_the_velocity_limit_of_its_own_time).
        x = x + pinv @ (q - racks)
        x = x + pinv @ (q - self._racks(x))
        if configuration_problem(self.geometry, x):
            return q, v, a
        racks = self._racks(x)
        self.config, self._config_racks = x, (x, racks)
        return racks, v - n * (n @ v), a - n * (n @ a)


@dataclasses.dataclass
class Plan:
    """A prepared move: the goal, the state it starts from, its path samples (ControllerCore)."""

    x: np.ndarray                  # goal configuration (5,)
    target: np.ndarray             # goal racks (6,) [m]
    scaling: float
    duration: float                # requested [s] (0: as fast as the limits allow)
    state: tuple                   # Ruckig's (position, velocity, acceleration) it starts from
    duration_planned: float = 0.0  # [s]
    times: np.ndarray = None       # (_PATH_SAMPLES,) [s]
    samples: np.ndarray = None     # (_PATH_SAMPLES, 6) rack sets along the path [m]
    guess: np.ndarray = None       # configuration near the first sample (or None)


def path_problem(geometry, samples, times, guess):
    """Why a planned rack path leaves the arm's limits, or ''.

    ``samples`` (N, 6) rack sets at ``times`` (N,) [s], each estimated from the two before,
    extrapolated along the path (``guess`` for the first; fewer Gauss-Newton iterations than
    from the one before alone). A module-level function of picklable arguments: the
    controller node runs it in its worker process.
    """
    previous = None
    for t, q in zip(times, samples, strict=True):
        starts = [guess] if previous is None or guess is None else [2 * guess - previous, guess]
        for k, start in enumerate(starts):
            try:
                estimate = configuration_from_racks(geometry, q, initial=start, tol=1e-9).x
                break
            except ConfigurationError as exc:
                # Refused only as from the sample before (the extrapolation is a shortcut).
                if k == len(starts) - 1:
                    return 'leaves the arm at t = %.3g s: %s' % (t, exc)
        previous, guess = guess, estimate
    return ''


def prepare_tip_goals(geometry, tier):
    """Build what :func:`solve_tip_goal` needs for ``tier`` ahead of the first goal.

    The IK's table of cold starts (built once per process, geometry and tier: 0.1 s, which
    the first tip goal would otherwise wait).
    """
    start_table(geometry, make_tier(tier))


def solve_tip_goal(geometry, tier, position, direction, seed):
    """Inverse kinematics of a tip goal: an IKResult, or the refusing Outcome.

    A module-level function of picklable arguments: the controller node runs it in its worker
    process (controller/offload.py).
    """
    try:
        return solve_ik(geometry, position, direction, tier=tier, seed=seed, position_tol=1e-7,
                        direction_tol=1e-7)
    except KinematicsError as exc:
        return Outcome(False, ErrorCode.INVALID_INPUT, 'tip target refused: %s' % exc)


def tip_goal_configuration(result):
    """The configuration (5,) of a solved tip goal, or the refusing Outcome.

    ``result`` is what :func:`solve_tip_goal` returned: an IKResult or an Outcome.
    """
    if isinstance(result, Outcome):
        return result
    if not result.converged:
        return Outcome(False, ErrorCode.UNREACHABLE, 'tip target unreachable: %s'
                       % result.message, target=result.x)
    return result.x


def _check_scaling(speed_scaling, minimum):
    if isinstance(speed_scaling, bool) or not isinstance(speed_scaling, (int, float)):
        return Outcome(False, ErrorCode.INVALID_INPUT, 'speed scaling must be a number, got %r'
                       % (speed_scaling,))
    scaling = 1.0 if speed_scaling == 0 else float(speed_scaling)
    if not (math.isfinite(scaling) and minimum <= scaling <= 1):
        return Outcome(False, ErrorCode.INVALID_INPUT,
                       'speed scaling must be in [%g, 1] (0 means 1; '
                       'min_speed_scaling bounds it), got %r' % (minimum, speed_scaling))
    return scaling
