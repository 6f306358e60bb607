"""Every writable parameter of every node, set at run time over the parameter service: its effect.

Issue 22 found ``home_length`` declared writable while every set of it failed. Here:

- every node of the stack is started and asked (list and describe) which parameters it takes at
  run time; that set must be exactly :data:`WRITABLE`, the parameters this module tests, so a
  new writable parameter without a test fails here;
- ``use_sim_time`` (writable in every ROS node) is refused by each with the reason;
- each writable parameter of the controller and the drives is set while the stack runs and its
  effect is checked on the arm: the rack limits bound the commanded stream and lengthen the
  plan as physics says, the model tier changes where the arm goes, the interpolation whether
  every commanded rack set is consistent, the timeouts decide when the controller holds,
  stops or refuses, the drives' watchdog trips after the time set.
"""

import os
import signal
import time

import numpy as np
import pytest
from dsbeam_control.error_codes import ErrorCode
from ros_helpers import HERE, DriveClient, spin_until

INSTALL = os.path.join(os.path.dirname(HERE), 'ros2_ws', 'install')
LIB = os.path.join(INSTALL, 'dsbeam_control', 'lib', 'dsbeam_control')
SIM = os.path.join(INSTALL, 'dsbeam_sim_node', 'lib', 'dsbeam_sim_node', 'sim_node')

PEER = '/parameter_peer'

# What each node takes at run time (besides use_sim_time, refused by all): the tests below.
WRITABLE = {
    'controller': {'max_velocity', 'max_acceleration', 'max_jerk', 'tracking_tolerance',
                   'feedback_timeout', 'target_timeout', 'home_length', 'ik_tier',
                   'interpolation', 'drive_status_timeout'},
    'sim_node': {'watchdog_timeout'},
    'can_driver': {'watchdog_timeout'},
    'can_driver_services': set(),
    'recorder': set(),
    'viewer': set(),
}


def parameter_msg(name, value):
    """An rcl_interfaces/Parameter of a Python float, int, bool or str."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    if isinstance(value, bool):
        pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
    elif isinstance(value, float):
        pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
    elif isinstance(value, int):
        pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
    else:
        pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
    return Parameter(name=name, value=pv)


def call(node, executor, srv_type, name, request, timeout=15.0):
    """One service call from ``node``; its response (asserts on none)."""
    from ros_helpers import call_service
    client = node.create_client(srv_type, name)
    try:
        response = call_service(executor, client, request, timeout)
    finally:
        node.destroy_client(client)
    assert response is not None, name + ' did not answer'
    return response


def set_parameter(node, executor, target, name, value):
    """Set ``name`` of node ``target`` (a name relative to ``node``'s namespace); its result."""
    from rcl_interfaces.srv import SetParameters
    request = SetParameters.Request(parameters=[parameter_msg(name, value)])
    return call(node, executor, SetParameters, target + '/set_parameters', request).results[0]


def writable_parameters(node, executor, target):
    """The names of ``target``'s parameters whose descriptor is not read-only."""
    from rcl_interfaces.srv import DescribeParameters, ListParameters
    names = call(node, executor, ListParameters, target + '/list_parameters',
                 ListParameters.Request()).result.names
    descriptors = call(node, executor, DescribeParameters, target + '/describe_parameters',
                       DescribeParameters.Request(names=list(names))).descriptors
    assert len(descriptors) == len(names), target
    return {d.name for d in descriptors if not d.read_only}


@pytest.mark.ros
def test_every_node_takes_at_run_time_exactly_the_parameters_tested_here(
        ros_context, child_process, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    starts = [[SIM], [os.path.join(LIB, 'controller')],
              # In a namespace of its own: its joint_states are not a second feedback source.
              [os.path.join(LIB, 'can_driver'), '-r', '__ns:=' + PEER, '-p', 'emulate:=true'],
              [os.path.join(LIB, 'recorder'), '-p', 'bag_path:=%s' % (tmp_path / 'bag')],
              [os.path.join(LIB, 'viewer'), '-p', 'port:=0']]
    for argv in starts:
        child_process([argv[0], '--ros-args', *argv[1:]])
    node = rclpy.create_node('parameter_tester', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        def running():
            return set(WRITABLE) <= {n for n, _ in node.get_node_names_and_namespaces()}
        assert spin_until(executor, running, 60.0), node.get_node_names_and_namespaces()
        for name, expected in WRITABLE.items():
            target = PEER + '/' + name if name.startswith('can_driver') else name
            writable = writable_parameters(node, executor, target)
            assert writable - {'use_sim_time'} == expected, (name, writable)
            refused = set_parameter(node, executor, target, 'use_sim_time', True)
            assert not refused.successful and 'steady clock' in refused.reason, (name, refused)
    finally:
        executor.shutdown()
        node.destroy_node()


# ------------------------------------------------------------------------------- the controller
def _move(stack, config):
    """Move to ``config`` (5,) and wait until the controller holds there.

    Returns (the response, the commands streamed meanwhile). A loaded machine slows a motion
    (the loop cannot keep its rate), so the end is the controller's HOLDING, not the plan's
    duration. Only the commands stamped after the request count: on a loaded machine this
    process may still be taking the previous move's from its queue.
    """
    stack.commands.clear()
    requested = time.time_ns()
    response = stack.move(config=config)
    if response.error_code == ErrorCode.FEEDBACK_LOST:
        # A whole-machine stall (1.5 s seen here) left the controller without
        # joint_states past its timeout when the goal came; it holds until they resume, as it
        # should. These checks are about parameters: the goal is asked again once it holds.
        assert stack.controller_mode('HOLDING', 20.0), response.message
        requested = time.time_ns()
        response = stack.move(config=config)
    assert response.success, response.message
    stack.spin_for(response.planned_duration)
    assert stack.controller_mode('HOLDING', 20.0), 'the move to %s did not end' % (config,)
    return response, [c for c in stack.commands
                      if c.header.stamp.sec * 1_000_000_000 + c.header.stamp.nanosec > requested]


def _stream(commands, field):
    return np.array([getattr(c, field) for c in commands])


def _check_rack_limits(stack, set_param):
    from test_controller import time_steps
    stroke = 0.03          # every rack travels 30 mm between L = 0.2 and 0.23 (straight)
    baseline, _ = _move(stack, [0.23, 0, 0, 0, 0])
    _move(stack, [0.2, 0, 0, 0, 0])
    # Lower limits: the stream keeps within them, and the plan cannot be shorter than the
    # limit allows for the stroke (bang-bang times: s/v, 2 sqrt(s/a), (32 s/j)^(1/3)).
    cases = (('max_velocity', 0.01, 'velocity', stroke / 0.01),
             ('max_acceleration', 0.05, 'acceleration', 2 * np.sqrt(stroke / 0.05)),
             ('max_jerk', 0.5, 'jerk', (32 * stroke / 0.5) ** (1 / 3)))
    for name, value, field, shortest in cases:
        default = stack.children_parameters[name]
        assert value < default
        result = set_param('controller', name, value)
        assert result.successful, result.reason
        response, commands = _move(stack, [0.23, 0, 0, 0, 0])
        if field == 'jerk':
            peak = np.max(np.abs(np.diff(_stream(commands, 'acceleration'), axis=0))
                          / time_steps(commands))
        else:
            peak = np.max(np.abs(_stream(commands, field)))
        assert 0.5 * value < peak <= value * 1.001, (name, peak)
        assert response.planned_duration >= shortest > baseline.planned_duration, (
            name, response.planned_duration, shortest)
        assert set_param('controller', name, default).successful
        _move(stack, [0.2, 0, 0, 0, 0])


def _inconsistency(positions):
    """Largest distance [m] of rack sets (N, 6) from the nearest consistent one."""
    from dsbeam_control.kinematics import (
        ArmGeometry,
        configuration_from_racks,
        rack_lengths_exact,
    )
    g = ArmGeometry.default()
    worst = 0.0
    for q in positions:
        x = configuration_from_racks(g, q, validate=False).x
        worst = max(worst, float(np.max(np.abs(rack_lengths_exact(g, x) - q))))
    return worst


def _check_interpolation(stack, set_param):
    # From one bend to the opposite one: rack interpolation commands the straight line between
    # the two rack sets, whose sets are off every consistent one (six racks, five degrees of
    # freedom) by what the model says for that line; task interpolation commands a consistent
    # set every cycle.
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    g = ArmGeometry.default()
    start, end = ([0.2, 0.0, b, 0.0, 0.0] for b in (8.0, -8.0))
    line = [rack_lengths_exact(g, start) + t * (rack_lengths_exact(g, end)
                                                - rack_lengths_exact(g, start))
            for t in np.linspace(0.0, 1.0, 41)]
    predicted = _inconsistency(line)
    inconsistency = {}
    for strategy in ('rack', 'task'):
        assert set_param('controller', 'interpolation', strategy).successful
        _move(stack, start)
        _, commands = _move(stack, end)
        inconsistency[strategy] = _inconsistency(_stream(commands, 'position')[::5])
        _move(stack, [0.2, 0, 0, 0, 0])
    # Sampled every fifth command, the rack line comes within half of the line's worst.
    assert 0.5 * predicted < inconsistency['rack'] <= predicted + 1e-9, (inconsistency,
                                                                          predicted)
    assert inconsistency['task'] < 1e-9 < predicted, (inconsistency, predicted)


def _check_ik_tier(stack, set_param):
    from dsbeam_control.controller.core import solve_tip_goal
    from dsbeam_control.kinematics import ArmGeometry
    from dsbeam_control.kinematics.tiers import make_tier
    g = ArmGeometry.default()
    exact = make_tier('exact_3d')
    # An S-bend, where the first-order model's solution puts the tip off the target.
    position, rotation = exact.tip_pose(g, np.array([0.25, 3.0, 0.0, 0.0, 4.0]))
    direction = rotation[:, 2]                           # the tip's z axis
    errors = {}
    for tier in ('first_order', 'exact_3d'):
        assert set_param('controller', 'ik_tier', tier).successful
        _move(stack, [0.2, 0, 0, 0, 0])
        response = stack.move(tip=position, direction=direction)
        assert response.success, response.message
        stack.spin_for(response.planned_duration)
        assert stack.controller_mode('HOLDING', 20.0)
        stack.spin_for(0.3)                                  # the servos settle (10 ms lag)
        expected = solve_tip_goal(g, tier, list(position), list(direction),
                                  np.array([0.2, 0, 0, 0, 0])).x
        got = [response.target.length, *response.target.a, *response.target.b]
        np.testing.assert_allclose(got, expected, atol=1e-5)   # the tier's own solution
        # The arm (the simulator is exact) ends where the exact model puts that solution's tip.
        predicted = np.linalg.norm(exact.tip_pose(g, expected)[0] - position)
        errors[tier] = (np.linalg.norm(stack.tip() - position), predicted)
    (exact_error, _), (first_error, first_predicted) = errors['exact_3d'], errors['first_order']
    assert exact_error < 5e-5 and first_predicted > 1e-4, errors
    assert abs(first_error - first_predicted) < 5e-5, errors
    _move(stack, [0.2, 0, 0, 0, 0])


def _check_home_length(stack, set_param):
    refused = set_param('controller', 'home_length', 0.9)      # outside the arm
    assert not refused.successful and refused.reason
    assert set_param('controller', 'home_length', 0.23).successful
    response = stack.command('controller/home')
    assert response.success, response.message
    assert spin_until(stack.executor, lambda: stack.truth and abs(
        stack.truth[-1].configuration.length - 0.23) < 5e-4, 20.0)
    assert set_param('controller', 'home_length', 0.2).successful
    _move(stack, [0.2, 0, 0, 0, 0])


def _check_tracking_tolerance(stack, set_param):
    # Below the servo lag: a motion aborts and brakes; back up, the same motion arrives.
    assert set_param('controller', 'tracking_tolerance', 1e-6).successful
    assert stack.move(config=[0.3, 0, 0, 0, 0]).success
    assert stack.controller_mode('HOLDING', 10.0)
    assert stack.racks()[0] < 0.25, stack.racks()             # stopped well short
    assert set_param('controller', 'tracking_tolerance', 0.01).successful
    _move(stack, [0.2, 0, 0, 0, 0])
    assert abs(stack.truth[-1].configuration.length - 0.2) < 5e-4


def _check_target_timeout(stack, set_param):
    from dsbeam_msgs.msg import TaskGoal
    publisher = stack.node.create_publisher(TaskGoal, 'controller/target', 10)
    assert spin_until(stack.executor, lambda: publisher.get_subscription_count() >= 1, 10.0)

    def target_once(length):
        goal = TaskGoal(type=0, speed_scaling=1.0)
        goal.configuration.length = length
        publisher.publish(goal)
    # Long enough: one target, never renewed, is followed to the end (100 mm, about 2.1 s).
    assert set_param('controller', 'target_timeout', 10.0).successful
    target_once(0.3)
    assert spin_until(stack.executor, lambda: stack.truth and abs(
        stack.truth[-1].configuration.length - 0.3) < 5e-4, 20.0)
    # Short: the same target is dropped after 0.3 s and the arm brakes (at most 0.05 m/s for
    # 0.3 s and the braking: about 15 mm of the 100).
    assert set_param('controller', 'target_timeout', 0.3).successful
    target_once(0.2)
    stack.spin_for(1.0)
    assert stack.controller_mode('HOLDING', 20.0)
    stack.spin_for(0.3)
    assert 0.25 < stack.truth[-1].configuration.length < 0.299, stack.truth[-1].configuration
    assert set_param('controller', 'target_timeout', 0.5).successful
    stack.node.destroy_publisher(publisher)
    _move(stack, [0.2, 0, 0, 0, 0])


def _modes_while_sim_stopped(stack, seconds):
    """The controller modes reported while sim_node is stopped (SIGSTOP) for ``seconds``."""
    from diagnostic_msgs.msg import DiagnosticArray
    from ros_helpers import controller_diagnostic_name
    name, modes = controller_diagnostic_name(stack.node), []

    def note(msg):
        modes.extend(kv.value for s in msg.status if s.name == name for kv in s.values
                     if kv.key == 'mode')
    sub = stack.node.create_subscription(DiagnosticArray, 'diagnostics', note, 50)
    # The controller publishes a mode change once, at once: the new subscription must be
    # matched before it (its 1 Hz diagnostics arriving shows it is), or that one is missed.
    assert spin_until(stack.executor, lambda: modes, 10.0), 'no diagnostics from the controller'
    modes.clear()
    sim = stack.children.children[stack.children.names.index('sim_node')]
    os.kill(sim.pid, signal.SIGSTOP)
    try:
        stack.spin_for(seconds)
    finally:
        os.kill(sim.pid, signal.SIGCONT)
    stack.node.destroy_subscription(sub)
    return modes


def _check_feedback_timeout(stack, set_param):
    # drive_status_timeout (2 s here) is above the 1 s stop: only the feedback timeout acts.
    assert set_param('controller', 'feedback_timeout', 5.0).successful
    assert 'FEEDBACK_LOST' not in _modes_while_sim_stopped(stack, 1.0)
    assert stack.controller_mode('HOLDING', 10.0)
    assert set_param('controller', 'feedback_timeout', 0.3).successful
    assert 'FEEDBACK_LOST' in _modes_while_sim_stopped(stack, 1.0)
    assert stack.controller_mode('HOLDING', 10.0)               # back once feedback is
    assert set_param('controller', 'feedback_timeout', 1.0).successful


def _move_while_sim_stopped(stack, seconds):
    """Request a 2 mm move after sim_node was stopped for ``seconds``; the response."""
    sim = stack.children.children[stack.children.names.index('sim_node')]
    os.kill(sim.pid, signal.SIGSTOP)
    try:
        stack.spin_for(seconds)
        return stack.move(config=[0.202, 0, 0, 0, 0])
    finally:
        os.kill(sim.pid, signal.SIGCONT)


def _check_drive_status_timeout(stack, set_param):
    assert set_param('controller', 'feedback_timeout', 5.0).successful
    assert set_param('controller', 'drive_status_timeout', 0.5).successful
    refused = _move_while_sim_stopped(stack, 1.2)
    assert not refused.success and 'no drive status for' in refused.message, refused.message
    assert stack.controller_mode('HOLDING', 10.0)
    assert set_param('controller', 'drive_status_timeout', 10.0).successful
    accepted = _move_while_sim_stopped(stack, 1.2)
    assert accepted.success, accepted.message
    assert spin_until(stack.executor, lambda: stack.truth and abs(
        stack.truth[-1].configuration.length - 0.202) < 5e-4, 10.0)
    for name, value in (('drive_status_timeout', 2.0), ('feedback_timeout', 1.0)):
        assert set_param('controller', name, value).successful
    _move(stack, [0.2, 0, 0, 0, 0])


CONTROLLER_CHECKS = {
    ('max_velocity', 'max_acceleration', 'max_jerk'): _check_rack_limits,
    ('interpolation',): _check_interpolation,
    ('ik_tier',): _check_ik_tier,
    ('home_length',): _check_home_length,
    ('tracking_tolerance',): _check_tracking_tolerance,
    ('target_timeout',): _check_target_timeout,
    ('feedback_timeout',): _check_feedback_timeout,
    ('drive_status_timeout',): _check_drive_status_timeout,
}


@pytest.mark.ros
def test_every_writable_controller_parameter_takes_effect_at_run_time(ros_context):
    from dsbeam_control.controller.node import controller_parameters
    from dsbeam_control.kinematics import ArmGeometry
    from test_controller import Stack
    covered = {name for names in CONTROLLER_CHECKS for name in names}
    assert covered == WRITABLE['controller']
    s = Stack(ros_context)
    s.children_parameters = {row.name: row.default
                             for row in controller_parameters(ArmGeometry.default())}

    def set_param(node, name, value):
        return set_parameter(s.node, s.executor, node, name, value)
    try:
        s.enable()
        for names, check in CONTROLLER_CHECKS.items():
            check(s, set_param)
            assert s.children.alive(), 'a node died while checking %s' % (names,)
    finally:
        s.close()


# ------------------------------------------------------------------------------------ the drives
@pytest.mark.ros
@pytest.mark.parametrize('driver', ['sim_node', 'can_driver'])
def test_the_drives_watchdog_timeout_takes_effect_at_run_time(ros_context, child_process,
                                                              driver):
    argv = ([SIM] if driver == 'sim_node'
            else [os.path.join(LIB, 'can_driver'), '-p', 'emulate:=true'])
    proc = child_process([argv[0], '--ros-args', *argv[1:], '-p', 'watchdog_timeout:=3.0'])
    client = DriveClient(ros_context)

    def tripped_within(seconds):
        """Stream the racks for 0.5 s, then nothing: whether the watchdog trips in time."""
        started = client.repeat(client.racks(), 0.5)        # the last command's time
        client.status.clear()
        hit = spin_until(client.executor,
                         lambda: client.status and client.status[-1].watchdog_tripped, seconds)
        return hit, time.monotonic() - started
    try:
        assert spin_until(client.executor, lambda: client.joints and client.status, 30.0), (
            proc.stop())
        assert client.command('enable').success
        hit, _ = tripped_within(1.5)
        assert not hit, client.status[-1].message             # 3 s: not within 1.5 s
        result = set_parameter(client.node, client.executor, driver, 'watchdog_timeout', 0.3)
        assert result.successful, result.reason
        refused = set_parameter(client.node, client.executor, driver, 'watchdog_timeout', 0.0)
        assert not refused.successful and refused.reason       # below its range
        client.repeat(client.racks(), 0.5)                    # following again
        hit, after = tripped_within(3.0)
        assert hit and after >= 0.25, after                   # 0.3 s, give or take a cycle
        assert 'watchdog' in client.status[-1].message
    finally:
        client.executor.shutdown()
        client.node.destroy_node()
