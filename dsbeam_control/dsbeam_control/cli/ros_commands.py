"""``dsbeam move | follow | stop | home | state | scene load | enable``: the stack without ros2cli.

Each command starts a short-lived node (loopback discovery, the caller's ROS_DOMAIN_ID), calls
the controller or the simulator with a timeout, prints one JSON object with ``success``,
``error_code`` and ``message`` and returns a non-zero exit code on failure.
"""

import json
import math

import numpy as np

from ..error_codes import ErrorCode
from ..kinematics import RACK_NAMES
from ..kinematics.so3 import matrix_from_quaternion
from ..spinning import AwakeDeadline, call_with_resend, spin_until
from .files import InputFileError, read_trajectory

RESEND_PERIOD = 3.0   # [s] an unanswered service request is sent again after this


class RosClient:
    """A node and an executor of its own; every wait has a deadline.

    The node lives in the arm's ``namespace`` and uses relative names (``controller/move_to``,
    ``joint_states``), so they resolve to that arm's interface.
    """

    def __init__(self, name='dsbeam_cli', namespace='/'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        self.context = Context()
        # Python's own Ctrl-C handling, not rclpy's: rclpy's would shut the context down before
        # the command could stop the motion it started (run() below).
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._clients = {}     # one client per service: a new one waits for discovery again

    def close(self):
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` or ``timeout`` s of awake time; return whether it held."""
        return spin_until(self.executor, predicate, timeout)

    def call(self, srv_type, name, request, timeout, resend=RESEND_PERIOD):
        """Call a service; return (response or None, error text).

        An unanswered request is sent again every ``resend`` s until ``timeout``: right after
        discovery a response can be lost (the server answers before it matched this client's
        response reader). Every dsbeam service may run twice: the drive and scene services are
        idempotent and a repeated goal replaces itself.
        """
        client = self._clients.get(name)
        if client is None:
            client = self._clients[name] = self.node.create_client(srv_type, name)
        response, ready = call_with_resend(self.executor, client, request, timeout, resend)
        if response is not None:
            return response, ''
        if not ready:
            return None, 'service %s is not available (is the stack up? dsbeam bringup --sim)' % (
                name)
        return None, 'service %s did not answer within %g s' % (name, timeout)

    def latest(self, msg_type, topic, timeout):
        """The next message on ``topic`` within ``timeout`` seconds, or None."""
        box = []
        sub = self.node.create_subscription(msg_type, topic, box.append, 10)
        ok = self.spin_until(lambda: box, timeout)
        self.node.destroy_subscription(sub)
        return box[-1] if ok else None


def _fail(message, code=ErrorCode.TIMEOUT):
    return {'success': False, 'error_code': code, 'message': message}


def _from_response(response):
    return {'success': bool(response.success), 'error_code': int(response.error_code),
            'message': response.message}


def state_dict(msg):
    """The arm state message as the JSON object ``dsbeam state`` prints."""
    p, q = msg.tip_pose.position, msg.tip_pose.orientation
    rot = matrix_from_quaternion(q.x, q.y, q.z, q.w)
    return {'length': msg.configuration.length, 'a': list(msg.configuration.a),
            'b': list(msg.configuration.b),
            'tip': {'position': [p.x, p.y, p.z], 'rotation': rot.tolist()},
            'tip_angle': list(msg.tip_angle), 'mean_angle': list(msg.mean_angle),
            'residual': msg.consistency_residual, 'racks': list(msg.rack_position),
            'valid': msg.valid, 'tier': msg.tier, 'tier_reason': msg.tier_reason,
            'ignored': list(msg.ignored)}


def _goal_from_args(args):
    from dsbeam_msgs.msg import TaskGoal
    goal = TaskGoal()
    if args.tip is not None:
        if args.direction is None:
            raise ValueError('--tip needs --direction DX DY DZ')
        goal.type = TaskGoal.TYPE_TIP_TARGET
        goal.tip_target.position.x, goal.tip_target.position.y, goal.tip_target.position.z = (
            args.tip)
        d = goal.tip_target.direction
        d.x, d.y, d.z = args.direction
    elif args.length is not None:
        if args.a is None or args.b is None:
            raise ValueError('--length needs --a AX AY and --b BX BY')
        goal.type = TaskGoal.TYPE_CONFIGURATION
        goal.configuration.length = args.length
        goal.configuration.a, goal.configuration.b = list(args.a), list(args.b)
    else:
        raise ValueError('give --tip X Y Z --direction DX DY DZ, or --length L --a AX AY --b BX BY')
    values = [*args.tip, *args.direction] if args.tip is not None else [
        args.length, *args.a, *args.b]
    if not all(math.isfinite(v) for v in values):
        raise ValueError('goal values must be finite, got %s' % values)
    goal.speed_scaling = args.speed
    return goal


def _arm_state(client, timeout):
    from dsbeam_msgs.msg import ArmState
    return client.latest(ArmState, 'controller/arm_state', timeout)


MAX_TIMEOUT = 86400.0  # [s] the longest wait any command accepts


def check_arguments(args):
    """Why the command line's numbers cannot be used, or '' (every wait must end)."""
    if not (math.isfinite(args.timeout) and 0 < args.timeout <= MAX_TIMEOUT):
        return '--timeout must be in (0, %g] s, got %r' % (MAX_TIMEOUT, args.timeout)
    if args.command == 'move':
        if not (math.isfinite(args.tolerance_counts) and 0 < args.tolerance_counts <= 1e6):
            return '--tolerance-counts must be in (0, 1e6], got %r' % args.tolerance_counts
        if not math.isfinite(args.duration) or args.duration < 0:
            return '--duration must be a finite number >= 0, got %r' % args.duration
    return ''


def _loop_report(client, timeout=1.5):
    """The controller's loop figures from its next diagnostics ({key: float}), or {}."""
    from diagnostic_msgs.msg import DiagnosticArray

    from ..controller.node import diagnostic_name
    name = diagnostic_name(client.node.get_namespace().rstrip('/') + '/controller')
    found = {}

    def note(msg):
        for status in msg.status:
            if status.name == name:
                for kv in status.values:
                    try:
                        found[kv.key] = float(kv.value)
                    except ValueError:
                        pass
    sub = client.node.create_subscription(DiagnosticArray, 'diagnostics', note, 10)
    client.spin_until(lambda: found, timeout)
    client.node.destroy_subscription(sub)
    return found


def why_not_reached(loop):
    """What the controller's loop figures say about a goal not reached in time, or ''."""
    from ..controller.timing import SLOW_LOOP
    try:
        recent, configured = loop['recent_rate_hz'], loop['configured_rate_hz']
        lost = loop['motion_time_lost_s']
    except KeyError:
        return ''
    text = '; the control loop ran at %.0f Hz of its %.0f Hz (%.0f %%)' % (
        recent, configured, 100.0 * recent / configured if configured else 0.0)
    if lost > 0.05 or recent < SLOW_LOOP * configured:
        text += (' and the motion was slowed: it fell %.3g s behind its plan in late cycles '
                 '(the machine cannot give the loop its rate)' % lost)
    return text


def _racks_now(client, timeout):
    from sensor_msgs.msg import JointState
    msg = client.latest(JointState, 'joint_states', timeout)
    if msg is None:
        return None
    try:
        order = [list(msg.name).index(n) for n in RACK_NAMES]
        return np.array(msg.position, dtype=float)[order]
    except (ValueError, IndexError):
        return None


def move(args, client):
    """Move to a goal and wait until every rack is within the tolerance of its target.

    "Reached" is decided where the arm is measured: the racks, within ``--tolerance-counts``
    encoder counts. The tip error (controller estimate against the planned tip pose) is
    reported beside it; from quantised encoders it cannot resolve better than ~0.1 mm.
    """
    from dsbeam_msgs.srv import MoveTo
    try:
        goal = _goal_from_args(args)
    except ValueError as exc:
        return _fail(str(exc), -1)
    goal.duration = float(args.duration)
    response, error = client.call(MoveTo, 'controller/move_to', MoveTo.Request(goal=goal),
                                  args.timeout)
    if response is None:
        return _fail(error)
    out = _from_response(response)
    if not response.success:
        return out
    target = np.array([response.target.length, *response.target.a, *response.target.b])
    rack_target = np.array(response.rack_target)
    p = response.target_tip_pose.position
    target_tip = np.array([p.x, p.y, p.z])
    tolerance = args.tolerance_counts * args.arm.encoder_step
    deadline = AwakeDeadline(args.timeout + response.planned_duration)
    client.spin_until(lambda: False, response.planned_duration)
    rack_error = None
    while not deadline.expired():
        racks = _racks_now(client, 1.0)
        if racks is not None:
            rack_error = float(np.max(np.abs(racks - rack_target)))
            if rack_error <= tolerance:
                break
    state = _arm_state(client, 1.0)
    tip_error = None
    if state is not None:
        q = state.tip_pose.position
        tip_error = float(np.linalg.norm(np.array([q.x, q.y, q.z]) - target_tip))
    out.update({'planned_duration': response.planned_duration,
                'rack_error': rack_error, 'rack_error_counts': (
                    None if rack_error is None else rack_error / args.arm.encoder_step),
                'tolerance_counts': args.tolerance_counts, 'tip_error': tip_error,
                'target_tip': target_tip.tolist(),
                'target': {'length': target[0], 'a': target[1:3].tolist(),
                           'b': target[3:5].tolist()}})
    if rack_error is None or rack_error > tolerance:
        loop = _loop_report(client)
        out.update(success=False, error_code=ErrorCode.TIMEOUT, loop=loop,
                   message='goal not reached within %g s after the planned %.3g s: racks %s '
                   'counts from the target (tolerance %g counts)%s' % (
                       args.timeout, response.planned_duration,
                       'unknown' if rack_error is None else '%.3g' % (
                           rack_error / args.arm.encoder_step), args.tolerance_counts,
                       why_not_reached(loop)))
    else:
        out['message'] = 'goal reached: racks within %.3g counts of the target' % (
            rack_error / args.arm.encoder_step)
    return out


def simple(service):
    """A Command service call: stop, home on the controller; enable/disable/recover drives."""
    names = {'stop': 'controller/stop', 'home': 'controller/home',
             'enable': 'drive/enable', 'disable': 'drive/disable',
             'recover': 'drive/recover'}

    def run(args, client):
        from dsbeam_msgs.srv import Command
        response, error = client.call(Command, names[service], Command.Request(), args.timeout)
        return _fail(error) if response is None else _from_response(response)
    return run


def state(args, client):
    """Print the controller's arm state estimate."""
    msg = _arm_state(client, args.timeout)
    if msg is None:
        return _fail('no arm state on controller/arm_state within %g s' % args.timeout)
    return {'success': True, 'error_code': 0, 'message': 'ok', **state_dict(msg)}


def scene_load(args, client):
    """Load a scene file into the simulator."""
    import os

    from dsbeam_msgs.srv import LoadScene
    request = LoadScene.Request(scene_file=os.path.abspath(args.file))
    response, error = client.call(LoadScene, 'sim_node/load_scene', request, args.timeout)
    if response is None:
        return _fail(error)
    out = _from_response(response)
    out.update(tier=response.tier, tier_reason=response.tier_reason,
               ignored=list(response.ignored))
    return out


def _trajectory_goal(path):
    from dsbeam_msgs.action import FollowTaskTrajectory
    from dsbeam_msgs.msg import TaskGoal, TrajectoryWaypoint

    from ..ros_msgs import duration_msg
    trajectory = read_trajectory(path)
    goal = FollowTaskTrajectory.Goal()
    goal.speed_scaling = trajectory['speed_scaling']
    for wp in trajectory['waypoints']:
        w = TrajectoryWaypoint()
        w.time_from_start = duration_msg(wp['time'])
        if 'tip' in wp:
            w.goal.type = TaskGoal.TYPE_TIP_TARGET
            p, d = w.goal.tip_target.position, w.goal.tip_target.direction
            p.x, p.y, p.z = wp['tip']
            d.x, d.y, d.z = wp['direction']
        else:
            w.goal.type = TaskGoal.TYPE_CONFIGURATION
            w.goal.configuration.length = wp['length']
            w.goal.configuration.a = wp['a']
            w.goal.configuration.b = wp['b']
        goal.waypoints.append(w)
    return goal, trajectory['waypoints'][-1]['time']


def follow(args, client):
    """Send a follow_trajectory goal from a YAML file; print the result."""
    from action_msgs.msg import GoalStatus
    from rclpy.action import ActionClient

    from dsbeam_msgs.action import FollowTaskTrajectory
    try:
        goal, total = _trajectory_goal(args.file)
    except InputFileError as exc:
        return _fail(str(exc), -1)
    action = ActionClient(client.node, FollowTaskTrajectory, 'controller/follow_trajectory')
    if not client.spin_until(action.server_is_ready, args.timeout):
        return _fail('follow_trajectory action is not available')
    feedback = []
    sent = action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    if not client.spin_until(sent.done, args.timeout):
        return _fail('the controller did not answer the goal within %g s' % args.timeout)
    if not sent.result().accepted:
        return _fail('goal rejected by the controller', -1)
    result_future = sent.result().get_result_async()
    if not client.spin_until(result_future.done, args.timeout + total + 10.0):
        return _fail('no result within the timeout')
    answer = result_future.result()
    result = answer.result
    succeeded = answer.status == GoalStatus.STATUS_SUCCEEDED and result.error_code == 0
    message = result.message or 'goal ended with status %d and no message' % answer.status
    return {'success': succeeded, 'error_code': int(result.error_code) if (
                succeeded or result.error_code) else -99,
            'message': message, 'tip_error': result.final_tip_error,
            'feedback_messages': len(feedback)}


def run(command, args):
    """Run one ROS command of the CLI; print its JSON; return the exit code."""
    client = RosClient(namespace=args.namespace)
    try:
        try:
            out = command(args, client)
        except KeyboardInterrupt:
            out = _interrupted(args, client)
    finally:
        client.close()
    print(json.dumps(out))
    return 130 if out.get('error_code') == ErrorCode.CANCELED else (0 if out.get('success')
                                                                   else 1)


# The commands that start a motion: Ctrl-C on them stops it, as cancelling a goal does.
MOTION_COMMANDS = ('move', 'follow', 'home')


def _interrupted(args, client):
    """The answer to Ctrl-C: a command that started a motion stops it first."""
    if args.command not in MOTION_COMMANDS:
        return _fail('interrupted (Ctrl-C)', ErrorCode.CANCELED)
    from dsbeam_msgs.srv import Command
    response, error = client.call(Command, 'controller/stop', Command.Request(), 5.0)
    if response is not None and response.success:
        return _fail('interrupted (Ctrl-C): the motion was stopped (%s)' % response.message,
                     ErrorCode.CANCELED)
    return _fail('interrupted (Ctrl-C); stopping the motion failed: %s: run dsbeam stop' % (
        error or response.message), ErrorCode.CANCELED)
