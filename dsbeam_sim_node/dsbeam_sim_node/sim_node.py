"""sim_node: the kinematic simulator behind the hardware driver's interfaces.

Same interfaces as the CAN driver, so the controller cannot tell them apart:

- reads ``rack_command`` (dsbeam_msgs/RackCommand);
- publishes ``joint_states`` (sensor_msgs/JointState, six racks) at ``rate`` and
  ``drive_status`` (dsbeam_msgs/DriveStatus, on change and at 10 Hz);
- serves ``drive/{enable,disable,stop,recover}`` (dsbeam_msgs/Command).

The simulator adds its ground truth: ``~/arm_state`` (dsbeam_msgs/ArmState, loads included),
``~/backbone`` (nav_msgs/Path), ``~/markers`` (visualization_msgs/MarkerArray) in dsbeam_base,
and ``~/load_scene`` (dsbeam_msgs/LoadScene), served by a companion node on its own thread
(``SceneServices``): files are never read on the thread of the servo loop.

The servo loop runs on a thread of its own, woken at absolute deadlines (DeadlineLoop, as the
controller's): each step takes the rack commands that arrived (polled.py), steps the servos and
publishes ``joint_states``; after a step, when due, it publishes the arm state (a heavy model,
statics or disks, is evaluated on a worker thread instead). The visuals and the status at 10 Hz
run on a second thread (PeriodicTasks); the executor only serves the requests; all share one
lock with the servo loop. The arm state and the visuals are computed again only when the racks
moved.
"""

import collections
import threading
import time

import numpy as np
from dsbeam_control.arm_state_codec import ArmStateEncoder
from dsbeam_control.controller.loop import (
    MAX_PRIORITY,
    DeadlineLoop,
    OnDemand,
    PeriodicTasks,
    share_interpreter_lock_promptly,
)
from dsbeam_control.drive.commands import CommandError, RackCommandValidator
from dsbeam_control.drive.sources import CommandInbox
from dsbeam_control.drive.state import DriveStateMachine, StepGuard
from dsbeam_control.kinematics import (
    RACK_NAMES,
    ArmGeometry,
    GeometryError,
    KinematicsError,
    rack_lengths_exact,
)
from dsbeam_control.node_tools import (
    STREAM_DEPTH,
    GuardedNode,
    command_sources_warning,
    declare_drive_guards,
    run_node,
)
from dsbeam_control.parameters import Param, declare_table
from dsbeam_control.polled import PolledSubscription
from dsbeam_control.ros_msgs import path_msg
from dsbeam_control.stream_codec import Decoder, Encoder
from nav_msgs.msg import Path
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from dsbeam_msgs.msg import ArmState, DriveStatus, ErrorCode, RackCommand
from dsbeam_msgs.srv import Command, LoadScene

from .arm_model import ArmModel
from .markers import arm_markers
from .scene import Scene, SceneError, load_scene_file, parse_scene
from .servo import RealTimeSteps, ServoBank, ServoParameters

STATUS_PERIOD = 0.1  # [s] drive_status besides every change
MAX_CATCH_UP = 2.0   # [s] of servo steps a late tick may owe (their cost stays bounded)

# Read at start-up only (the servo model and timers are built from them) but watchdog_timeout.
SIM_PARAMETERS = (
    Param('geometry_file', '', 'arm geometry YAML; empty: the embedded default arm'),
    Param('rate', 250.0, 'servo step and joint_states rate [Hz]', 10.0, 2000.0),
    Param('loop_priority', 0, 'SCHED_FIFO priority of the servo loop thread; 0: normal '
          'scheduling; refused by the system: normal scheduling and a warning', 0, MAX_PRIORITY),
    Param('state_rate', 50.0, 'arm state rate [Hz] (at most one per servo step)', 1.0, 500.0),
    Param('visual_rate', 10.0, 'path/markers rate [Hz]', 0.1, 60.0),
    Param('watchdog_timeout', 0.2, 'command timeout [s]', 0.01, 10.0, read_only=False),
    Param('initial_length', 0.2, 'starting L, straight [m]', 0.0, 10.0),
    Param('servo_lag', 0.01, 'servo time constant [s]', 0.0, 1.0),
    Param('servo_backlash', 0.0, 'rack backlash [m]', 0.0, 1e-3),
    Param('servo_noise', 0.0, 'encoder noise std [m]', 0.0, 1e-3),
    Param('servo_quantise', True, 'quantise reported positions to the encoder step'),
    Param('servo_seed', 0, 'noise seed'),
    Param('scene_file', '', 'scene YAML at start-up; empty: free space (later: ~/load_scene)'),
)


class SimNode(GuardedNode):
    """Thin ROS glue around the servo bank, the drive state machine and the arm model."""

    def __init__(self):
        self.drive = None      # built once the parameters are read
        self._loop = self._heavy_state = None
        super().__init__('sim_node')
        # The servo loop runs on its own thread; the callbacks share its state under this lock.
        self._lock = threading.RLock()
        self.serialize_callbacks(self._lock)
        share_interpreter_lock_promptly()
        values = declare_table(self, SIM_PARAMETERS, self._apply_parameter)
        resume, jump, inconsistency = declare_drive_guards(self)
        try:
            path = values['geometry_file']
            self.geometry = ArmGeometry.load(path) if path else ArmGeometry.default()
        except GeometryError as exc:
            raise SystemExit('sim_node: %s' % exc) from None
        scene = Scene()
        scene_file = values['scene_file']
        if scene_file:
            try:
                scene = load_scene_file(scene_file)
            except SceneError as exc:
                raise SystemExit('sim_node: %s' % exc) from None
        self.model = ArmModel(self.geometry, scene,
                              tracking=values['state_rate'] < values['rate'])
        length = values['initial_length']
        start = rack_lengths_exact(self.geometry, [length, 0, 0, 0, 0])
        g = self.geometry
        self.servos = ServoBank(ServoParameters(
            max_velocity=g.rack_max_velocity, max_acceleration=g.rack_max_acceleration,
            lag=values['servo_lag'],
            encoder_step=g.encoder_step if values['servo_quantise'] else 0.0,
            backlash=values['servo_backlash'],
            noise=values['servo_noise'],
            seed=values['servo_seed']), start)
        self.drive = DriveStateMachine(values['watchdog_timeout'], resume, jump, StepGuard(
            self.geometry.rack_max_velocity, self.geometry.rack_max_acceleration))
        self.validate = RackCommandValidator(self.geometry, inconsistency)
        self.refused_commands = 0
        self.snapshot = self.model.evaluate(start)
        self._last_status = None

        self.joint_pub = self.create_publisher(JointState, 'joint_states', STREAM_DEPTH)
        self.status_pub = self.create_publisher(DriveStatus, 'drive_status', 10)
        self.state_pub = self.create_publisher(ArmState, '~/arm_state', 10)
        self.path_pub = self.create_publisher(Path, '~/backbone', 10)
        self.marker_pub = self.create_publisher(MarkerArray, '~/markers', 10)
        # Taken raw by the servo loop and decoded without message objects (stream_codec.py).
        self._commands = PolledSubscription(self, RackCommand, 'rack_command', 10, raw=True,
                                            reliable=False)
        self._decode = Decoder()
        for name in ('enable', 'disable', 'stop', 'recover'):
            self.create_service(Command, 'drive/' + name, self._drive_service(name))
        self._calls = collections.deque()     # work handed to this thread (SceneServices)
        self.inbox = CommandInbox(self._now)

        self.dt = 1.0 / values['rate']
        self._real_time = RealTimeSteps(self.dt, MAX_CATCH_UP / self.dt)
        self._published = None           # the snapshot of the last ArmState published
        self._step_stamp = (0, 0)         # (sec, nanosec) of the servos' newest state
        self._state_encoder = ArmStateEncoder()
        self._visuals = (None, None, None)   # (snapshot, Path, MarkerArray) last published
        self._publish_loop = None
        self._joint_encoder = Encoder('', RACK_NAMES)
        self._no_tensions = np.zeros(6)
        # The arm state at state_rate runs on the servo loop's thread, after a step (the
        # loop's ``after``): on a thread of its own it woke once more per state and contended
        # with the loop for the interpreter lock (doc/performance.md). A model that takes
        # milliseconds to seconds (statics, disks) is evaluated on a thread of its own instead,
        # woken only for it; the servos go on meanwhile.
        self._heavy_state = OnDemand(
            self._publish_state, 'model_worker',
            lambda exc: self.report_callback_error('model worker', exc))
        self._loop = DeadlineLoop(
            self.dt, self._step, name='servo_loop', lock=self._lock,
            on_error=lambda exc: self.report_callback_error('servo loop', exc),
            priority=values['loop_priority'], capacity=1000,
            after=PeriodicTasks([(1.0 / values['state_rate'], self._state_due)])).start()
        if self._loop.priority_refused:
            self.get_logger().warning('%s: the servo loop runs with normal scheduling'
                                      % self._loop.priority_refused)
        # The visuals and the status at 10 Hz on a thread of their own, not on the executor
        # (polled.py says why) nor on the servo loop (a backbone and its markers take
        # milliseconds).
        tasks = PeriodicTasks([(1.0 / values['visual_rate'], self._publish_visuals),
                               (STATUS_PERIOD, self._publish_status)])
        self._publish_loop = DeadlineLoop(
            tasks.period, tasks, name='publish_loop',
            on_error=lambda exc: self.report_callback_error('publish loop', exc),
            capacity=100).start()
        self.get_logger().info('sim_node ready: scene "%s", physics %s (%s)'
                               % (scene.name, self.model.physics, self.model.physics_reason))

    # ------------------------------------------------------------------------------ parameters
    def _apply_parameter(self, name, value):
        # Only watchdog_timeout may change at run time (the others are read-only).
        if name == 'watchdog_timeout' and self.drive is not None:
            self.drive.watchdog_timeout = value

    # -------------------------------------------------------------------------------- callbacks
    def _now(self):
        return time.monotonic()

    def _on_command(self, raw, info):
        try:
            self.inbox.put(self._decode(raw), info)
        except ValueError as exc:
            self._refuse(exc)

    def _apply_command(self, msg):
        try:
            positions, velocities = self.validate(msg.name, msg.first, msg.second, msg.third)
        except CommandError as exc:
            return self._refuse(exc)
        offset = float(np.max(np.abs(positions - self.servos.rack)))
        # The step guard uses the sender's velocities only when it sent them.
        ok, code, reason = self.drive.accept_command(
            self._now(), offset, positions, velocities if len(msg.second) else None, msg.stamp)
        if ok:
            self.servos.command(positions, velocities)
        elif code == ErrorCode.OUT_OF_LIMITS:   # a jump; disabled or in fault, commands are ignored
            self._refuse(reason)

    def _refuse(self, reason):
        self.refused_commands += 1
        self.get_logger().warning('rack command refused (%d so far): %s'
                                  % (self.refused_commands, reason), throttle_duration_sec=1.0)

    def _step(self):
        self._run_calls()
        # The newest command wins: the servos take one set-point per step, so commands faster
        # than the servo rate are checked (and counted) only when a step uses them.
        self._commands.take(self._on_command)
        msg, refused = self.inbox.take()
        if refused is not None:
            self._refuse(refused)
        elif msg is not None:
            self._apply_command(msg)
        now = self._now()
        # The drives run in real time: the steps a late tick missed are taken one tick later,
        # towards the newest command (RealTimeSteps), so simulated racks do not lag the clock.
        # A tick after a stall of this process judges no watchdog: the gap is this process's
        # own stall, not the command source's. Merely late ticks (jitter, a loaded machine) do
        # judge it: under sustained load every tick is a little late, and a dead command source
        # must still trip the watchdog.
        steps = self._real_time.steps(now)
        if (not self._real_time.stalled and self.drive.check_watchdog(now)) or (
                not self.drive.moving):
            self.servos.hold()
        for _ in range(steps):
            self.servos.step(self.dt)
        tensions = self.snapshot.tensions
        # The node's ROS time is the system clock (use_sim_time is refused, node_tools), read
        # here without the Time object rclpy's Clock.now builds per call.
        sec, nanosec = self._step_stamp = divmod(time.time_ns(), 1_000_000_000)
        self.joint_pub.publish(self._joint_encoder.encode(
            sec, nanosec, self.servos.measured(), self.servos.velocity,
            tensions if len(tensions) == 6 else self._no_tensions))
        if (self.drive.state, self.drive.watchdog_tripped) != self._last_status:
            self._publish_status()

    def _state_due(self):
        # On the servo loop's thread. The running model's evaluation is the one thread's
        # at a time: a heavy one runs on the worker, and while it does, it publishes.
        if self._heavy_state.busy:
            return
        if self.model.physics == 'kinematic':
            self._publish_state()
        else:
            self._heavy_state.request()

    def _publish_state(self):
        # Stamped on the system clock (this node's ROS time), as joint_states are: an arm that
        # holds, or a scene loaded since the last state, now; racks that moved, with the stamp
        # of the servo step they are from (the joint_states of the same racks), not the time
        # of this publish up to a period later.
        sec, nanosec = divmod(time.time_ns(), 1_000_000_000)
        with self.callback_section():
            snapshot, model, racks = self.snapshot, self.model, None
            # A scene loaded since the last state is published as it was evaluated.
            if snapshot is self._published and not np.array_equal(self.servos.rack,
                                                                   snapshot.racks):
                racks = self.servos.rack.copy()
                sec, nanosec = self._step_stamp
        if racks is not None:
            # The racks moved: evaluate the model again, outside the servo loop's lock (the
            # services wait on it; a statics or disks solve, on the worker, takes milliseconds
            # to seconds). One thread at a time evaluates the running model (_state_due).
            fresh = model.evaluate(racks)
            with self.callback_section():
                if model is self.model and self.snapshot is snapshot:
                    self.snapshot = snapshot = fresh
        self._published = snapshot
        # As bytes (arm_state_codec.py); an unchanged snapshot is only stamped again.
        self.state_pub.publish(self._state_encoder.encode(snapshot, sec, nanosec))

    def _publish_visuals(self):
        # Outside the loop's lock: the snapshot is never mutated, only replaced, and the scene
        # it was evaluated in is read once.
        if not (self.path_pub.get_subscription_count()
                or self.marker_pub.get_subscription_count()):
            return        # nobody looks: not built (on the next look, at once)
        stamp = self.get_clock().now().to_msg()
        snapshot, path, markers = self._visuals
        if snapshot is not self.snapshot:
            snapshot, scene = self.snapshot, self.model.scene
            backbone, frames = self.model.backbone(snapshot)
            path = path_msg(backbone, stamp)
            markers = arm_markers(self.geometry, snapshot.x, backbone, frames, scene, stamp)
            self._visuals = snapshot, path, markers
        _restamp(path, markers, stamp)
        self.path_pub.publish(path)
        self.marker_pub.publish(markers)

    def _publish_status(self):
        # From the publish loop, the servo loop (on a change) and the services: the lock keeps
        # the state and the flags read together.
        with self.callback_section():
            state, tripped = self.drive.state, self.drive.watchdog_tripped
            message = self.drive.message + command_sources_warning(
                self, 'rack_command', self.inbox.sources.live(self._now()))
            msg = DriveStatus(state=int(state), name=list(RACK_NAMES),
                              rack_state=[int(state)] * 6, rack_error_code=[0] * 6,
                              watchdog_tripped=tripped, bus_load=0.0, message=message)
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.header.frame_id = 'dsbeam_base'
            self.status_pub.publish(msg)
            self._last_status = (state, tripped)

    def _drive_service(self, name):
        def handle(request, response):
            response.success, response.error_code, response.message = getattr(self.drive, name)()
            self.servos.hold()  # every transition starts from holding the current position
            self._publish_status()
            return response
        return handle

    def destroy_node(self):
        """Stop the servo and publish loops and the model worker before the node goes."""
        for loop in (self._loop, self._publish_loop, self._heavy_state):
            if loop is not None:
                loop.stop()
        return super().destroy_node()

    def on_servo_thread(self, fn, timeout=5.0):
        """Run ``fn()`` on the thread of the servo loop, at its next step; its result.

        For the companion's threads: the model changes only where the servos step. Raises
        TimeoutError when the loop did not take it within ``timeout`` seconds.
        """
        call = _Call(fn)
        self._calls.append(call)
        if not call.done.wait(timeout):
            raise TimeoutError('the servo loop did not take the request within %.3g s' % timeout)
        if call.error is not None:
            raise call.error
        return call.result

    def _run_calls(self):
        while self._calls:
            self._calls.popleft().run()

    def prepare_scene(self, scene):
        """A model of ``scene`` evaluated at the racks now (any thread but the servo loop's).

        Returns (model, snapshot); raises KinematicsError when the scene cannot be simulated
        here. A slow physics (disks) is evaluated here, not on the servo loop.
        """
        racks = self.on_servo_thread(lambda: self.servos.rack.copy())
        model = ArmModel(self.geometry, scene, tracking=self.model.tracking)
        return model, model.evaluate(racks)

    def install_scene(self, model, snapshot):
        """Make a prepared scene the running one (servo thread)."""
        self.model, self.snapshot = model, snapshot

    def scene_report(self):
        """(running scene name, physics, physics reason, ignored keys) (servo thread)."""
        m = self.model
        return m.scene.name, m.physics, m.physics_reason, list(m.ignored)


def _restamp(path, markers, stamp):
    """Stamp a backbone Path (and its poses) and a MarkerArray with ``stamp``."""
    path.header.stamp = stamp
    for pose in path.poses:
        pose.header.stamp = stamp
    for marker in markers.markers:
        marker.header.stamp = stamp


class _Call:
    """A function handed to the servo thread, with its result or error."""

    def __init__(self, fn):
        self.fn, self.done, self.result, self.error = fn, threading.Event(), None, None

    def run(self):
        try:
            self.result = self.fn()
        except Exception as exc:   # noqa: BLE001 - handed back to the caller's thread
            self.error = exc
        self.done.set()


class SceneServices(GuardedNode):
    """sim_node's ``~/load_scene`` on a node and thread of its own.

    A scene file is read and parsed here, never on the thread that runs the servo loop (a slow
    or odd file must not stop the servos, the watchdog or ``joint_states``); only the parsed
    scene is handed to that thread.
    """

    def __init__(self, sim):
        super().__init__(sim.get_name() + '_scenes')
        self.sim = sim
        self.create_service(LoadScene, sim.get_name() + '/load_scene', self._on_load_scene)

    def _on_load_scene(self, request, response):
        try:
            if bool(request.scene_yaml) == bool(request.scene_file):
                raise SceneError('give exactly one of scene_yaml and scene_file')
            scene = (parse_scene(request.scene_yaml) if request.scene_yaml
                     else load_scene_file(request.scene_file))
            model, snapshot = self.sim.prepare_scene(scene)
            self.sim.on_servo_thread(lambda: self.sim.install_scene(model, snapshot))
            ok, code, message = True, ErrorCode.SUCCESS, 'scene "%s" loaded' % scene.name
        except SceneError as exc:
            ok, code, message = False, ErrorCode.INVALID_SCENE, str(exc)
        except (KinematicsError, np.linalg.LinAlgError, FloatingPointError) as exc:
            ok, code, message = False, ErrorCode.INVALID_SCENE, (
                'scene cannot be simulated here: %s' % exc)
        except TimeoutError as exc:
            ok, code, message = False, ErrorCode.TIMEOUT, str(exc)
        try:
            name, tier, reason, ignored = self.sim.on_servo_thread(self.sim.scene_report)
        except TimeoutError as exc:
            name, tier, reason, ignored = '?', '', str(exc), []
        if not ok and 'stays' not in message:
            message = '%s; the running scene "%s" stays' % (message, name)
        response.success, response.error_code, response.message = ok, code, message
        response.tier, response.tier_reason, response.ignored = tier, reason, ignored
        return response


def main(args=None):
    """Run the simulator node (``ros2 run dsbeam_sim_node sim_node``)."""
    run_node(SimNode, args, companion=SceneServices)


def main_arm(args=None):
    """Run the simulator and the controller in one process (``ros2 run dsbeam_sim_node sim_arm``).

    The nodes, their names, parameters and interfaces are those of ``sim_node`` and
    ``controller`` run apart (give both parameter files); the streams between them are
    delivered inside the process, without the middleware's transport (doc/performance.md).
    """
    from dsbeam_control.controller.node import ControllerNode
    run_node(SimNode, args, companion=SceneServices, others=(ControllerNode,))


if __name__ == '__main__':
    main()
