"""controller: task-space goals to the rack command stream, at a fixed rate.

- ``~/move_to`` (dsbeam_msgs/MoveTo), ``~/stop`` and ``~/home`` (dsbeam_msgs/Command),
  ``~/follow_trajectory`` (dsbeam_msgs/FollowTaskTrajectory), ``~/target`` (dsbeam_msgs/TaskGoal,
  streaming: the latest wins, dropped after ``target_timeout``);
- ``~/forward_kinematics`` and ``~/inverse_kinematics`` model queries;
- reads ``joint_states`` and ``drive_status`` (taken by the cycle itself); publishes
  ``rack_command`` every cycle (from a thread woken at absolute deadlines, or with
  ``loop:=timer`` from an rclpy timer), the
  estimated ``~/arm_state`` (dsbeam_msgs/ArmState) and ``diagnostics`` (rate, jitter, overruns,
  stalls, the loop's scheduling, lateness and lock wait, mode, goal) on every mode change and
  once a second.

Every name is relative: ``--ros-args -r __ns:=/left`` moves the whole interface under ``/left``.
"""

import dataclasses
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.qos import DurabilityPolicy, QoSProfile
from sensor_msgs.msg import JointState

from dsbeam_msgs.action import FollowTaskTrajectory
from dsbeam_msgs.msg import ArmState, DriveStatus, ErrorCode, RackCommand, TaskGoal
from dsbeam_msgs.srv import Command, ForwardKinematics, InverseKinematics, MoveTo

from ..arm_state_codec import ArmStateEncoder
from ..drive.sources import SourceMonitor, sequence_of
from ..kinematics import (
    RACK_NAMES,
    ArmGeometry,
    GeometryError,
    KinematicsError,
    make_tier,
)
from ..kinematics.snapshot import ArmSnapshot
from ..kinematics.stream import TRACK_REANCHOR, RackStream
from ..kinematics.tiers import TIER_NAMES, tip_pose_streamed
from ..node_tools import SERVICE_QOS, STREAM_DEPTH, GuardedNode, run_node
from ..parameters import Param, declare_table
from ..polled import PolledSubscription
from ..ros_msgs import configuration_msg, configuration_vector, pose_msg
from ..stream_codec import Decoder, Encoder
from .core import (
    STRATEGIES,
    ControllerCore,
    GoalBounds,
    Limits,
    Mode,
    Outcome,
    path_problem,
    prepare_tip_goals,
    solve_tip_goal,
    tip_goal_configuration,
)
from .follow import follow_trajectory
from .loop import MAX_PRIORITY, DeadlineLoop, PeriodicTasks, share_interpreter_lock_promptly
from .offload import Offload
from .queries import forward_kinematics, inverse_kinematics
from .timing import CycleStats, slow_loop_warning

DIAGNOSTIC_TASK = 'control loop'
STATE_PERIOD = 0.02         # [s] the estimated ~/arm_state
DIAGNOSTICS_PERIOD = 1.0    # [s] diagnostics besides every mode change
WRITERS_PERIOD = 0.1        # [s] how often the graph is asked for other rack_command writers


def diagnostic_name(node_name):
    """The name of the controller's DiagnosticStatus, as diagnostic_updater names a task.

    ``node_name`` is the node's fully qualified name: two arms' statuses stay apart when their
    ``diagnostics`` topics are remapped onto one aggregator.
    """
    return '%s: %s' % (node_name, DIAGNOSTIC_TASK)


LOOPS = ('thread', 'timer')     # what runs the control cycle (the loop parameter)

GEOMETRY_PARAMETERS = (
    Param('geometry_file', '', 'arm geometry YAML; empty: the embedded default'),)


def controller_parameters(geometry):
    """The controller's parameters (after geometry_file: the rack limits come from the arm)."""
    return (
        Param('rate', 250.0, 'control rate [Hz]', 50.0, 1000.0),
        Param('loop', 'thread', 'what runs the control cycle: a thread of its own woken at '
              'absolute deadlines, or an rclpy timer on the executor', choices=LOOPS),
        Param('loop_priority', 50, 'SCHED_FIFO priority of the loop thread (loop:=thread); 0: '
              'normal scheduling; refused by the system: normal scheduling and a warning', 0,
              MAX_PRIORITY),
        Param('max_velocity', geometry.rack_max_velocity, 'rack velocity limit [m/s]', 1e-6,
              geometry.rack_max_velocity, read_only=False),
        Param('max_acceleration', geometry.rack_max_acceleration,
              'rack acceleration limit [m/s^2]', 1e-6, geometry.rack_max_acceleration,
              read_only=False),
        Param('max_jerk', geometry.rack_max_jerk, 'rack jerk limit [m/s^3]', 1e-6,
              geometry.rack_max_jerk, read_only=False),
        Param('tracking_tolerance', 2e-3, 'abort when a rack lags its command by more [m]',
              1e-6, 0.05, read_only=False),
        Param('feedback_timeout', 0.25, 'hold when joint_states is older [s]', 0.005, 5.0,
              read_only=False),
        Param('target_timeout', 0.5, 'drop a streamed target older than this [s]', 0.01, 10.0,
              read_only=False),
        Param('home_length', 0.2, 'home: straight at [m]', geometry.length_min,
              geometry.length_max, read_only=False),
        Param('ik_tier', 'exact_3d', 'model tier for inverse kinematics', choices=TIER_NAMES,
              read_only=False),
        Param('interpolation', 'task', 'task (consistent rack sets every cycle) or rack '
              '(straight line)', choices=STRATEGIES, read_only=False),
        Param('max_duration', 600.0, 'longest goal duration or trajectory time accepted [s]',
              1.0, 86400.0),
        Param('min_speed_scaling', 0.01, 'slowest goal speed scaling accepted [1]', 1e-3, 1.0),
        Param('drive_status_timeout', 1.0, 'refuse goals when drive_status is older [s]', 0.1,
              10.0, read_only=False),
        Param('max_waypoints', 1000, 'most waypoints a follow_trajectory goal may have', 1,
              100000),
    )


# Writable parameters that are an attribute of the core under another name.
_CORE_ATTRIBUTES = {'ik_tier': 'ik_tier', 'interpolation': 'strategy',
                    'tracking_tolerance': 'tracking_tolerance',
                    'feedback_timeout': 'feedback_timeout',
                    'drive_status_timeout': 'drive_status_timeout'}


SOURCE_TOPICS = ('joint_states', 'drive_status', 'rack_command')
# How the graph names the node of a writer whose participant is not discovered yet.
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'


def _dropped():
    return Outcome(False, ErrorCode.PREEMPTED, 'a newer goal arrived while this one was being '
                   'solved: dropped')


class ControllerNode(GuardedNode):
    """ROS glue around :class:`ControllerCore`."""

    def __init__(self):
        self.core = None             # built once the parameters are read
        self.latest_snapshot = None  # the newest estimate from joint_states
        super().__init__('controller')
        path = declare_table(self, GEOMETRY_PARAMETERS)['geometry_file']
        try:
            geometry = ArmGeometry.load(path) if path else ArmGeometry.default()
        except GeometryError as exc:
            raise SystemExit('controller: %s' % exc) from None
        self.geometry = geometry
        values = declare_table(self, controller_parameters(geometry), self._apply_parameter)
        self._loop = self._state_loop = None
        if values['loop'] == 'thread':
            # The cycle runs on its own thread; the callbacks share the core with it.
            self._core_lock = threading.RLock()
            self.serialize_callbacks(self._core_lock)
            share_interpreter_lock_promptly()
        rate = values['rate']
        self.core = ControllerCore(
            geometry, rate, Limits(values['max_velocity'], values['max_acceleration'],
                                   values['max_jerk']),
            values['interpolation'], values['ik_tier'], values['tracking_tolerance'],
            values['feedback_timeout'],
            GoalBounds(values['max_duration'], values['min_speed_scaling']),
            values['drive_status_timeout'])
        self._target_timeout = values['target_timeout']
        self.max_waypoints = values['max_waypoints']
        self._diagnosed_mode = None
        # A solver's answer wakes the executor: the callback awaiting it resumes at once (the
        # executor otherwise waits for its next request, up to run_node's 0.1 s).
        self._solved = self.create_guard_condition(lambda: None)
        self._offload = Offload(preload=('dsbeam_control.controller.core',),
                                on_done=self._solved.trigger)
        self._offload.prepare(prepare_tip_goals, geometry, values['ik_tier'])
        self._goal_serial = 0            # goals requested so far (the newest wins)
        self._target_busy, self._target_next = False, None
        self.stats = CycleStats(1.0 / rate)
        self.state_tier = make_tier('exact_3d')
        # The stream is written and read as bytes, without message objects (stream_codec.py).
        self._encoder = Encoder('dsbeam_base', RACK_NAMES)
        self._decode = Decoder()
        self._rack_orders = {}     # name order of joint_states -> indices in rack order
        # A command is stamped with the cycle time its set-point is for (the monotonic clock
        # the trajectory advances on, shifted onto ROS time once): stamp differences are the
        # exact time steps of the stream.
        self._stamp_offset_ns = (self.get_clock().now().nanoseconds
                                 - int(time.monotonic() * 1e9))
        # The estimate behind ~/arm_state, from one state to the next by a few chord steps
        # (kinematics/stream.py); the state loop's own.
        self._tracker = RackStream(geometry, reanchor_step=TRACK_REANCHOR)
        self._streamed = None
        self._action = None
        self._feedback_stamp = None     # (sec, nanosec) of the feedback core.measured is from
        self._state_stamp = None        # the stamp of the last ~/arm_state published
        self._state_encoder = ArmStateEncoder()    # the ArmState of latest_snapshot, as bytes

        self.command_pub = self.create_publisher(RackCommand, 'rack_command', STREAM_DEPTH)
        self.state_pub = self.create_publisher(ArmState, '~/arm_state', 10)
        # The tip pose of the newest accepted goal, latched: a viewer that starts later sees it.
        self.goal_pub = self.create_publisher(PoseStamped, '~/goal', QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.diag_pub = self.create_publisher(DiagnosticArray, 'diagnostics', 10)
        # The feedback and the drives' status are taken by the control cycle itself, at its
        # start (polled.py): no executor turn per message. The 250 Hz feedback is read best
        # effort (no acknowledgement per message; the next sample supersedes a lost one), the
        # drives' state changes reliably.
        self._joint_states = PolledSubscription(self, JointState, 'joint_states', 10, raw=True,
                                                reliable=False)
        self._drive_status = PolledSubscription(self, DriveStatus, 'drive_status', 10)
        # The one feedback source and the one command source this controller trusts: two
        # writers on joint_states, drive_status or rack_command (its own stream, read back raw,
        # undecoded) are told apart by their sequence numbers (drive/sources.py).
        self._sources = {topic: SourceMonitor() for topic in SOURCE_TOPICS}
        self._monitors = tuple(self._sources.values())
        self._source_conflicts = {}
        self._own_topic = PolledSubscription(self, RackCommand, 'rack_command', STREAM_DEPTH,
                                             raw=True, reliable=False)
        self._command_topic = self.resolve_topic_name('rack_command')
        self._read_back = True      # whether the graph shows another writer (until checked)
        # The callbacks that await the solver process share a reentrant group: in the default
        # (mutually exclusive) group an awaiting callback would hold the control timer off.
        solving = ReentrantCallbackGroup()
        self.create_subscription(TaskGoal, '~/target', self._on_target, 10,
                                 callback_group=solving)
        self.create_service(MoveTo, '~/move_to', self._on_move_to, callback_group=solving)
        self.create_service(Command, '~/stop', self._on_stop)
        self.create_service(Command, '~/home', self._on_home, callback_group=solving)
        self.create_service(ForwardKinematics, '~/forward_kinematics', self._on_fk,
                            callback_group=solving)
        self.create_service(InverseKinematics, '~/inverse_kinematics', self._on_ik,
                            callback_group=solving)
        ActionServer(self, FollowTaskTrajectory, '~/follow_trajectory',
                     self.serialized(self._execute_follow), goal_callback=self._accept_follow,
                     cancel_callback=lambda _: CancelResponse.ACCEPT,
                     goal_service_qos_profile=SERVICE_QOS, result_service_qos_profile=SERVICE_QOS,
                     cancel_service_qos_profile=SERVICE_QOS)
        # The lower-rate work runs off the executor (polled.py says why) and takes the callback
        # lock itself, only to read the core. The 50 Hz estimate runs on the control loop's
        # thread, after a cycle's command is out (DeadlineLoop's ``after``): on a thread of its
        # own it woke 50 times a second more and, while a state overlapped a cycle, both
        # threads waited for the interpreter lock in turn (doc/performance.md). The
        # diagnostics and the graph check (a second or more of work now and then, 10 Hz at
        # most) keep a thread of their own; with loop:=timer the estimate joins them.
        state = [(STATE_PERIOD, self._publish_state)]
        slow = [(DIAGNOSTICS_PERIOD, self._publish_diagnostics),
                (WRITERS_PERIOD, self._check_command_writers)]
        threaded = values['loop'] == 'thread'
        tasks = PeriodicTasks(slow if threaded else state + slow)
        self._state_loop = DeadlineLoop(
            tasks.period, tasks, name='state_loop',
            on_error=lambda exc: self.report_callback_error('state loop', exc),
            capacity=100).start()
        if threaded:
            self._loop = DeadlineLoop(
                1.0 / rate, self._cycle, name='control_loop', lock=self._core_lock,
                on_error=lambda exc: self.report_callback_error('control loop', exc),
                priority=values['loop_priority'],
                capacity=len(self.stats.periods),   # the same window as the stats
                after=PeriodicTasks(state)).start()
            if self._loop.priority_refused:
                self.get_logger().warning('%s: the loop runs with normal scheduling'
                                          % self._loop.priority_refused)
        else:
            self.create_timer(1.0 / rate, self._cycle)

    def on_callback_error(self, what, exc):
        """A failed callback may have started a motion it did not report: brake and hold."""
        if self.core is not None and self.core.mode in (Mode.MOVING, Mode.STOPPING):
            self._streamed = None
            self.core.stop()
            return 'braking to a hold'
        return 'holding, last good state kept'

    # ------------------------------------------------------------------------------ parameters
    def _apply_parameter(self, name, value):
        """A run-time change of a writable parameter, already checked against its row."""
        with self.callback_section():
            self._apply_checked(name, value)

    def _apply_checked(self, name, value):
        core = self.core
        if name in ('max_velocity', 'max_acceleration', 'max_jerk'):
            limits = dataclasses.asdict(core.limits)
            limits[name[len('max_'):]] = value
            core.limits = Limits(**limits)
        elif name == 'target_timeout':
            self._target_timeout = value
        elif name == 'home_length':
            pass      # read by every home request
        elif name == 'ik_tier':
            core.ik_tier = value
            self._offload.prepare(prepare_tip_goals, self.geometry, value)
        else:    # the core's attribute of the same meaning
            setattr(core, _CORE_ATTRIBUTES[name], value)

    # -------------------------------------------------------------------------------- callbacks
    def _seen(self, topic, info):
        """Note a message of ``topic``; whether its topic has two live sources now."""
        now = time.monotonic()
        if self._sources[topic].observe(sequence_of(info), now) and (
                UNKNOWN_NODE in self._source_conflicts.get(topic, UNKNOWN_NODE)):
            # Named from the graph; a writer's node is named there only once its participant
            # is discovered too, so the reason is asked again until every name is known.
            self._source_conflicts[topic] = self._conflict_reason(topic)
        return self._sources[topic].live(now)

    def _conflict_reason(self, topic):
        name = self.resolve_topic_name(topic)
        me = self.get_fully_qualified_name()
        names = sorted({('%s/%s' % (i.node_namespace, i.node_name)).replace('//', '/')
                        for i in self.get_publishers_info_by_topic(name)} - {me})
        who = ', '.join(names) or 'a publisher that left the graph'
        if topic == 'rack_command':
            return ('another node publishes on %s besides this controller (%s): holding, goals '
                    'refused until it stops' % (name, who))
        return ('two sources publish on %s (%s): holding the last command, goals refused until '
                'one stops' % (name, who))

    def _on_own_topic(self, raw, info):
        self._seen('rack_command', info)

    def _check_command_writers(self):
        # Two writers can interleave only while the graph shows another one (its reader
        # matches a writer no sooner than the graph has it): until then the cycle does not
        # read its own stream back (a raw take per cycle, for nothing).
        self._read_back = self.count_publishers(self._command_topic) > 1

    def _update_source_conflict(self, now):
        """The core's source_conflict from the monitors (the loop's cycle, under its lock)."""
        for monitor in self._monitors:          # the cycle's path: nothing allocated
            if monitor.live(now):
                break
        else:
            if self._source_conflicts:
                self._source_conflicts.clear()
            self.core.source_conflict = None
            return
        live = [t for t in SOURCE_TOPICS if self._sources[t].live(now)]
        for topic in list(self._source_conflicts):
            if topic not in live:
                del self._source_conflicts[topic]
        self.core.source_conflict = '; '.join(self._source_conflicts.get(t, t) for t in live
                                              ) or None

    def _on_joint_states(self, raw, info):
        if self._seen('joint_states', info):
            return          # whose racks these are cannot be told: not used
        try:
            msg = self._decode(raw)
            racks = msg.first[self._rack_order(msg.name)]
        except (ValueError, IndexError) as exc:
            self.get_logger().warning('ignoring joint_states without the six racks: %s' % exc,
                                      throttle_duration_sec=2.0)
            return
        if np.isfinite(racks).all():
            self.core.on_feedback(racks, time.monotonic())
            self._feedback_stamp = (msg.sec, msg.nanosec)

    def _rack_order(self, names):
        """Indices of the six racks in a joint_states name list (ValueError without one)."""
        key = tuple(names)
        order = self._rack_orders.get(key)
        if order is None:
            missing = [n for n in RACK_NAMES if n not in names]
            if missing:
                raise ValueError('no %s among %d names' % (', '.join(missing), len(names)))
            order = self._rack_orders[key] = np.array([names.index(n) for n in RACK_NAMES])
            if len(self._rack_orders) > 64:       # a source that changes its order each time
                self._rack_orders.clear()
        return order

    def _on_drive_status(self, msg, info):
        if self._seen('drive_status', info):
            return
        self.core.on_drive_status(msg.state, msg.watchdog_tripped, msg.message, time.monotonic())

    def _cycle(self):
        self.stats.tick(time.monotonic())
        if self._read_back:
            self._own_topic.take(self._on_own_topic)
        self._drive_status.take(self._on_drive_status)
        self._joint_states.take(self._on_joint_states)
        now = time.monotonic()
        if self._streamed is not None and now - self._streamed[1] > self._target_timeout:
            self._streamed = None
            if self.core.mode == Mode.MOVING:
                self.core.stop()
        self._update_source_conflict(now)
        command = self.core.step(now)
        if self.core.mode != self._diagnosed_mode:
            self._publish_diagnostics()   # every mode change at once, not only at 1 Hz
        if command is None:
            return
        q, v, a = command
        sec, nanosec = divmod(self._stamp_offset_ns + int(now * 1e9), 1_000_000_000)
        self.command_pub.publish(self._encoder.encode(sec, nanosec, q, v, a))
        self.stats.work_done(time.monotonic())

    def _outcome_to(self, response, outcome):
        response.success, response.error_code, response.message = (
            outcome.success, outcome.error_code, outcome.message)
        return response

    async def _plan_goal(self, goal):
        """Plan a TaskGoal; inverse kinematics and the path check run on the worker.

        The newest goal wins: one whose worker jobs finish after a newer goal was requested is
        dropped as PREEMPTED, never planned over the newer one.
        """
        now = time.monotonic()
        self._goal_serial += 1
        serial = self._goal_serial
        x = await self.goal_configuration(goal, self.core.config, lambda p, d: (
            self.core.check_tip_goal(p, d, goal.speed_scaling, goal.duration, now)))
        if isinstance(x, Outcome):
            return x
        return await self._start_configuration(x, goal.speed_scaling, goal.duration, serial)

    async def goal_configuration(self, goal, seed, before_solve=None):
        """The configuration (5,) a TaskGoal asks for, or the Outcome refusing it.

        The one dispatch on the goal type (goals, streamed targets, trajectory waypoints): a
        configuration as given (its limits are the plan's to check), a tip target through
        inverse kinematics on the worker from ``seed``; ``before_solve(position, direction)``
        may refuse a tip target before that (an Outcome) or let it pass (None).
        """
        if goal.type == TaskGoal.TYPE_CONFIGURATION:
            try:
                return configuration_vector(goal.configuration)
            except KinematicsError as exc:
                return Outcome(False, ErrorCode.INVALID_INPUT, 'goal refused: %s' % exc)
        if goal.type != TaskGoal.TYPE_TIP_TARGET:
            return Outcome(False, ErrorCode.INVALID_INPUT,
                           'goal type must be %d (configuration) or %d (tip target), got %d'
                           % (TaskGoal.TYPE_CONFIGURATION, TaskGoal.TYPE_TIP_TARGET, goal.type))
        p, d = goal.tip_target.position, goal.tip_target.direction
        position, direction = [p.x, p.y, p.z], [d.x, d.y, d.z]
        refused = before_solve(position, direction) if before_solve is not None else None
        if refused is not None:
            return refused
        result = await self.solve_on_worker(solve_tip_goal, self.geometry, self.core.ik_tier,
                                            position, direction, seed)
        return tip_goal_configuration(result)

    async def _start_configuration(self, x, speed_scaling, duration, serial):
        """Plan a move to configuration ``x``; its path is checked on the worker (8 ms).

        Started if no newer goal came meanwhile and the drives still can follow. A goal that
        preempts a motion is checked here (the plan must start from the state of the cycle
        that starts it, which moves on while the worker checks).
        """
        if serial != self._goal_serial:
            return _dropped()
        if self.core.mode == Mode.MOVING:
            return self.core.move_to_configuration(x, speed_scaling, duration,
                                                   time.monotonic())
        plan = self.core.prepare(x, speed_scaling, duration, time.monotonic())
        if isinstance(plan, Outcome):
            return plan
        problem = await self.solve_on_worker(path_problem, self.geometry, plan.samples,
                                             plan.times, plan.guess)
        if isinstance(problem, Outcome):
            return problem
        if serial != self._goal_serial:
            return _dropped()
        refused = self.core.refusal(time.monotonic())   # the drives may have changed meanwhile
        return refused if refused is not None else self.core.start(plan, problem)

    async def solve_on_worker(self, fn, *args):
        """``fn(*args)`` in the worker process; a BUSY Outcome when too many wait already."""
        future = self._offload.submit(fn, *args)
        if future is None:
            return Outcome(False, ErrorCode.BUSY, 'the solver has %d requests waiting: try '
                           'again' % self._offload.max_pending)
        return await future

    async def _on_move_to(self, request, response):
        if self._action is not None:
            response.success, response.error_code = False, ErrorCode.BUSY
            response.message = 'a follow_trajectory goal is running: cancel it first'
            return response
        outcome = await self._plan_goal(request.goal)
        if outcome.success:
            self._streamed = None   # a requested goal ends the stream (no stale-stream stop)
        self._outcome_to(response, outcome)
        if outcome.success:
            response.target = configuration_msg(outcome.target)
            response.rack_target = outcome.rack_target.tolist()
            response.planned_duration = outcome.duration
            response.target_tip_pose = self._publish_goal(outcome.target)
        return response

    def end_stream(self):
        """End the streaming target: a requested goal or a stop replaces it (no stale stop)."""
        self._streamed = None

    def _publish_goal(self, x):
        """Publish the tip pose of an accepted goal configuration on ``~/goal``; return it."""
        goal = PoseStamped(pose=pose_msg(*self.state_tier.tip_pose(self.geometry, x)))
        goal.header.stamp = self.get_clock().now().to_msg()
        goal.header.frame_id = 'dsbeam_base'
        self.goal_pub.publish(goal)
        return goal.pose

    async def _on_target(self, msg):
        # Latest wins: while one target is being solved, newer ones replace each other and
        # the newest is solved next; the rest are never solved.
        if self._target_next is not None or self._target_busy:
            self._target_next = msg
            return
        self._target_busy = True
        try:
            while msg is not None:
                outcome = await self._plan_goal(msg)
                if outcome.success:
                    self._streamed = (msg, time.monotonic())
                    self._publish_goal(outcome.target)
                elif outcome.error_code != ErrorCode.PREEMPTED:
                    self.get_logger().warning('streamed target refused: %s' % outcome.message,
                                              throttle_duration_sec=1.0)
                msg, self._target_next = self._target_next, None
        finally:
            self._target_busy = False

    def _on_stop(self, request, response):
        self._streamed = None
        return self._outcome_to(response, self.core.stop())

    async def _on_home(self, request, response):
        home = [self.get_parameter('home_length').value, 0.0, 0.0, 0.0, 0.0]
        self._goal_serial += 1
        outcome = await self._start_configuration(home, 1.0, 0.0, self._goal_serial)
        if outcome.success:
            self._streamed = None
        return self._outcome_to(response, outcome)

    async def _on_fk(self, request, response):
        if request.input not in (ForwardKinematics.Request.INPUT_CONFIGURATION,
                                 ForwardKinematics.Request.INPUT_RACKS):
            response.success, response.error_code = False, ErrorCode.INVALID_INPUT
            response.message = 'input must be %d (configuration) or %d (racks), got %d' % (
                ForwardKinematics.Request.INPUT_CONFIGURATION,
                ForwardKinematics.Request.INPUT_RACKS, request.input)
            return response
        racks = (list(request.rack_position)
                 if request.input == ForwardKinematics.Request.INPUT_RACKS else None)
        answer = await self.solve_on_worker(forward_kinematics, self.geometry,
                                            request.tier or 'exact_3d', racks,
                                            configuration_vector(request.configuration))
        if isinstance(answer, Outcome):
            return self._outcome_to(response, answer)
        x, residual, racks, p, rot = answer
        response.success, response.error_code, response.message = True, 0, 'ok'
        response.configuration = configuration_msg(x)
        response.rack_position = racks.tolist()
        response.consistency_residual = residual
        response.tip_pose = pose_msg(p, rot)
        return response

    async def _on_ik(self, request, response):
        p, d = request.target.position, request.target.direction
        seed = configuration_vector(request.seed) if request.use_seed else self.core.config
        answer = await self.solve_on_worker(inverse_kinematics, self.geometry, [p.x, p.y, p.z],
                                            [d.x, d.y, d.z], request.tier or self.core.ik_tier,
                                            seed)
        if isinstance(answer, Outcome):
            return self._outcome_to(response, answer)
        result, racks = answer
        response.success = bool(result.converged)
        response.error_code = 0 if result.converged else ErrorCode.UNREACHABLE
        response.message = result.message
        response.configuration = configuration_msg(result.x)
        response.rack_position = racks.tolist()
        response.tip_pose = pose_msg(result.position, result.rotation)
        response.converged = bool(result.converged)
        response.position_error = result.position_error
        response.direction_error = result.direction_error
        response.iterations = int(result.iterations)
        return response

    # --------------------------------------------------------------------------------- action
    def _accept_follow(self, goal):
        # Every goal is accepted and checked in the execute callback, so that a refusal comes
        # back with its error code and reason (a rejection carries neither).
        return GoalResponse.ACCEPT

    async def _execute_follow(self, goal_handle):
        self._action = goal_handle
        try:
            return await follow_trajectory(self, goal_handle)
        except Exception as exc:  # noqa: BLE001 - the node's boundary: abort, report, hold
            self.callback_errors += 1
            self.get_logger().error('follow_trajectory: %s: %s' % (type(exc).__name__, exc))
            self.core.stop()
            if goal_handle.is_active:
                goal_handle.abort()
            return FollowTaskTrajectory.Result(
                error_code=ErrorCode.INTERNAL,
                message='internal error (%s: %s): holding' % (type(exc).__name__, exc))
        finally:
            self._action = None

    # ---------------------------------------------------------------------------------- state
    def _publish_state(self):
        # The estimate is made outside the callback lock (a late cycle of loop:=thread
        # otherwise): the core replaces, never mutates, the arrays read here.
        with self.callback_section():
            mode, measured, stamp = self.core.mode, self.core.measured, self._feedback_stamp
        # Stamped with the joint_states the racks came from (the time the estimate is of), and
        # published once per new feedback: without one since the last state, nothing is new.
        if mode == Mode.WAITING or stamp == self._state_stamp:
            return
        self._state_stamp = sec, nanosec = stamp
        snapshot = self.latest_snapshot
        if snapshot is None or not np.array_equal(measured, snapshot.racks):
            # The racks moved: a new estimate (else the same one, stamped anew).
            try:
                x, residual, vector = self._tracker.track(measured)
            except KinematicsError as exc:
                self.get_logger().warning('state estimate failed: %s' % exc,
                                          throttle_duration_sec=2.0)
                return
            # To about 5e-7 m (a fifteenth of an encoder count) at a quarter of the cost.
            p, rot = tip_pose_streamed(x)
            self.latest_snapshot = ArmSnapshot(
                measured, x, p, rot, None, None, residual, vector / measured, np.zeros(0),
                'exact_3d', 'estimate from joint_states', (), True, 'ok')
        # As bytes (arm_state_codec.py); an unchanged estimate is only stamped again.
        self.state_pub.publish(self._state_encoder.encode(self.latest_snapshot, sec, nanosec))

    def destroy_node(self):
        """Stop the control and state loops and the solver before the node goes."""
        for loop in (self._loop, self._state_loop):
            if loop is not None:
                loop.stop()
        self._offload.close()
        return super().destroy_node()

    def _publish_diagnostics(self):
        # The statistics are read outside the callback lock (the loop thread writes their
        # rings meanwhile: a torn read moves one figure by one cycle at most).
        summary = self.stats.summary()
        if self._loop is not None:
            summary.update(self._loop.profile())
        configured = 1.0 / self.stats.nominal
        summary.update(configured_rate_hz=configured, recent_rate_hz=self.stats.recent_rate())
        with self.callback_section():
            mode, message, goal = self.core.mode, self.core.message, self.core.goal
            summary['motion_time_lost_s'] = self.core.motion_time_lost
            self._diagnosed_mode = mode
        slow = slow_loop_warning(summary['recent_rate_hz'], configured)
        status = DiagnosticStatus(name=diagnostic_name(self.get_fully_qualified_name()),
                                  hardware_id='dsbeam',
                                  message=message + ('; ' + slow if slow else ''))
        status.level = DiagnosticStatus.OK if not slow and mode not in (
            Mode.FEEDBACK_LOST, Mode.DRIVES_OFF, Mode.SOURCE_CONFLICT) else DiagnosticStatus.WARN
        status.values = [KeyValue(key=k, value='%.6g' % v) for k, v in summary.items()]
        status.values.append(KeyValue(key='mode', value=mode.name))
        status.values.append(KeyValue(key='loop', value='timer' if self._loop is None else
                                      'thread'))
        if self._loop is not None:
            status.values.append(KeyValue(key='loop_scheduling', value=self._loop.scheduling))
        status.values.append(KeyValue(key='callback_errors', value=str(self.callback_errors)))
        status.values.append(KeyValue(key='goal', value='none' if goal is None else
                                      ' '.join('%.5g' % v for v in goal[0])))
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.diag_pub.publish(msg)


def main(args=None):
    """Run the controller node (``ros2 run dsbeam_control controller``)."""
    run_node(ControllerNode, args)


if __name__ == '__main__':
    main()
