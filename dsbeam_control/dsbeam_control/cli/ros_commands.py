"""``dsbeam move | follow | stop | home | state | scene load | enable``: the stack without ros2cli.

Each command starts a short-lived node (loopback discovery, the caller's ROS_DOMAIN_ID), calls
the controller or the simulator with a timeout, prints one JSON object with ``success``,
``error_code`` and ``message`` and returns a non-zero exit code on failure.
"""

import json
import math
import time

import numpy as np
import yaml

TIMEOUT_CODE = -6


class RosClient:
    """A node and an executor of its own; every wait has a deadline."""

    def __init__(self, name='dsbeam_cli'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self):
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def spin_until(self, predicate, timeout):
        """Spin until ``predicate()`` or ``timeout`` seconds; return whether it held."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def call(self, srv_type, name, request, timeout):
        """Call a service; return (response or None, error text)."""
        client = self.node.create_client(srv_type, name)
        if not self.spin_until(client.service_is_ready, timeout):
            return None, 'service %s is not available (is the stack up? dsbeam bringup --sim)' % (
                name)
        future = client.call_async(request)
        if not self.spin_until(future.done, timeout):
            return None, 'service %s did not answer within %g s' % (name, timeout)
        return future.result(), ''

    def latest(self, msg_type, topic, timeout):
        """The next message on ``topic`` within ``timeout`` seconds, or None."""
        box = []
        sub = self.node.create_subscription(msg_type, topic, box.append, 10)
        ok = self.spin_until(lambda: box, timeout)
        self.node.destroy_subscription(sub)
        return box[-1] if ok else None


def _fail(message, code=TIMEOUT_CODE):
    return {'success': False, 'error_code': code, 'message': message}


def _from_response(response):
    return {'success': bool(response.success), 'error_code': int(response.error_code),
            'message': response.message}


def state_dict(msg):
    """The arm state message as the JSON object ``dsbeam state`` prints."""
    p, q = msg.tip_pose.position, msg.tip_pose.orientation
    rot = _rotation(q.x, q.y, q.z, q.w)
    return {'length': msg.configuration.length, 'a': list(msg.configuration.a),
            'b': list(msg.configuration.b),
            'tip': {'position': [p.x, p.y, p.z], 'rotation': rot.tolist()},
            'tip_angle': list(msg.tip_angle), 'mean_angle': list(msg.mean_angle),
            'residual': msg.consistency_residual, 'racks': list(msg.rack_position),
            'valid': msg.valid, 'tier': msg.tier, 'tier_reason': msg.tier_reason,
            'ignored': list(msg.ignored)}


def _rotation(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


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
    return client.latest(ArmState, '/controller/arm_state', timeout)


def move(args, client):
    """Move to a goal and wait until it is reached (or the timeout)."""
    from dsbeam_msgs.srv import MoveTo
    try:
        goal = _goal_from_args(args)
    except ValueError as exc:
        return _fail(str(exc), -1)
    response, error = client.call(MoveTo, '/controller/move_to', MoveTo.Request(goal=goal),
                                  args.timeout)
    if response is None:
        return _fail(error)
    out = _from_response(response)
    if not response.success:
        return out
    target = np.array([response.target.length, *response.target.a, *response.target.b])
    deadline = time.monotonic() + max(args.timeout, response.planned_duration + 2.0)
    from ..kinematics import ArmGeometry, make_tier
    geometry = ArmGeometry.default()
    target_tip = make_tier('exact_3d').tip_pose(geometry, target)[0]
    if args.tip is not None:
        target_tip = np.array(args.tip)
    client.spin_until(lambda: False, response.planned_duration)
    tip_error = None
    while time.monotonic() < deadline:
        state = _arm_state(client, 1.0)
        if state is not None:
            p = state.tip_pose.position
            tip_error = float(np.linalg.norm(np.array([p.x, p.y, p.z]) - target_tip))
            if tip_error < args.tolerance:
                break
    out.update({'planned_duration': response.planned_duration, 'tip_error': tip_error,
                'target': {'length': target[0], 'a': target[1:3].tolist(),
                           'b': target[3:5].tolist()}})
    if tip_error is None or tip_error >= args.tolerance:
        out.update(success=False, error_code=TIMEOUT_CODE,
                   message='goal not reached within %g s (tip error %s m)' % (
                       args.timeout, tip_error))
    else:
        out['message'] = 'goal reached'
    return out


def simple(service):
    """A Command service call: stop, home on the controller; enable/disable/recover drives."""
    names = {'stop': '/controller/stop', 'home': '/controller/home',
             'enable': '/dsbeam/drive/enable', 'disable': '/dsbeam/drive/disable',
             'recover': '/dsbeam/drive/recover'}

    def run(args, client):
        from dsbeam_msgs.srv import Command
        response, error = client.call(Command, names[service], Command.Request(), args.timeout)
        return _fail(error) if response is None else _from_response(response)
    return run


def state(args, client):
    """Print the controller's arm state estimate."""
    msg = _arm_state(client, args.timeout)
    if msg is None:
        return _fail('no arm state on /controller/arm_state within %g s' % args.timeout)
    return {'success': True, 'error_code': 0, 'message': 'ok', **state_dict(msg)}


def scene_load(args, client):
    """Load a scene file into the simulator."""
    import os

    from dsbeam_msgs.srv import LoadScene
    request = LoadScene.Request(scene_file=os.path.abspath(args.file))
    response, error = client.call(LoadScene, '/sim_node/load_scene', request, args.timeout)
    if response is None:
        return _fail(error)
    out = _from_response(response)
    out.update(tier=response.tier, tier_reason=response.tier_reason,
               ignored=list(response.ignored))
    return out


def follow(args, client):
    """Send a follow_trajectory goal from a YAML file; print the result."""
    from rclpy.action import ActionClient

    from dsbeam_msgs.action import FollowTaskTrajectory
    from dsbeam_msgs.msg import TaskGoal, TrajectoryWaypoint

    from ..ros_msgs import duration_msg
    try:
        with open(args.file) as stream:
            data = yaml.safe_load(stream)
        goal = FollowTaskTrajectory.Goal()
        goal.speed_scaling = float(data.get('speed_scaling', 1.0))
        for wp in data['waypoints']:
            w = TrajectoryWaypoint()
            w.time_from_start = duration_msg(float(wp['time']))
            if 'tip' in wp:
                w.goal.type = TaskGoal.TYPE_TIP_TARGET
                p, d = w.goal.tip_target.position, w.goal.tip_target.direction
                p.x, p.y, p.z = (float(v) for v in wp['tip'])
                d.x, d.y, d.z = (float(v) for v in wp['direction'])
            else:
                w.goal.type = TaskGoal.TYPE_CONFIGURATION
                w.goal.configuration.length = float(wp['length'])
                w.goal.configuration.a = [float(v) for v in wp['a']]
                w.goal.configuration.b = [float(v) for v in wp['b']]
            goal.waypoints.append(w)
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        return _fail('cannot read trajectory file %s: %s (format: waypoints: [{time, tip, '
                     'direction} or {time, length, a, b}])' % (args.file, exc), -1)
    action = ActionClient(client.node, FollowTaskTrajectory, '/controller/follow_trajectory')
    if not client.spin_until(action.server_is_ready, args.timeout):
        return _fail('follow_trajectory action is not available')
    feedback = []
    sent = action.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    if not client.spin_until(sent.done, args.timeout) or not sent.result().accepted:
        return _fail('goal rejected', -1)
    result_future = sent.result().get_result_async()
    total = goal.waypoints[-1].time_from_start.sec + 10.0
    if not client.spin_until(result_future.done, max(args.timeout, total)):
        return _fail('no result within the timeout')
    result = result_future.result().result
    return {'success': result.error_code == 0, 'error_code': int(result.error_code),
            'message': result.message, 'tip_error': result.final_tip_error,
            'feedback_messages': len(feedback)}


def run(command, args):
    """Run one ROS command of the CLI; print its JSON; return the exit code."""
    client = RosClient()
    try:
        out = command(args, client)
    finally:
        client.close()
    print(json.dumps(out))
    return 0 if out.get('success') else 1
