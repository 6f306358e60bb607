"""Controller and simulator over real DDS, apart or in one process: sim-in-the-loop tests."""

import json
import os
import shutil
import subprocess
import time

import numpy as np
import pytest
from dsbeam_control.error_codes import ErrorCode
from dsbeam_control.spinning import AwakeDeadline, spin_for
from ros_helpers import HERE, call_service, spin_until, wait_for_controller_mode

LOADED_MACHINE = ('tracking_tolerance:=0.01', 'feedback_timeout:=1.0', 'drive_status_timeout:=2.0')
# The simulator's watchdog on a loaded machine: a whole-machine stall of 1.5 s was seen here
# (controller and simulator both), and the watchdog judges the commands it has taken.
LOADED_WATCHDOG = 'watchdog_timeout:=3.0'
RACKS = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']


class Stack:
    """sim_node and controller as child processes, plus the test's client node."""

    def __init__(self, context, controller_params=(), driver_params=(LOADED_WATCHDOG,),
                 namespace='/', one_process=False):
        import rclpy
        from dsbeam_control.bringup import Stack as ChildStack
        from rclpy.executors import SingleThreadedExecutor

        from dsbeam_msgs.msg import ArmState, RackCommand
        # The timeouts of a loaded machine (these tests are about other things; each timeout has
        # tests of its own that set it): on 2 cores shared with other work the simulator and
        # the controller, both Python, can be starved for a few hundred milliseconds, which
        # trips the shipped 0.2 s watchdog, the 0.25 s feedback timeout and the 2 mm tracking
        # abort. Later parameters win, so a test's own settings override these.
        self.children = ChildStack(sim=True, params=[*LOADED_MACHINE, *controller_params],
                                   quiet=True, driver_params=driver_params, namespace=namespace,
                                   one_process=one_process)
        # The test's node lives in the arm's namespace: its relative names are that arm's.
        self.node = rclpy.create_node('controller_tester', namespace=namespace, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.truth, self.commands = [], []
        self.node.create_subscription(ArmState, 'sim_node/arm_state', self.truth.append, 100)
        self.node.create_subscription(RackCommand, 'rack_command', self.commands.append,
                                      1000)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.children.stop()

    def spin_for(self, seconds):
        spin_for(self.executor, seconds)

    def call(self, srv_type, name, request, timeout=15.0, resend=3.0):
        client = self.node.create_client(srv_type, name)
        response = call_service(self.executor, client, request, timeout, resend)
        assert response is not None, name + ' did not answer'
        return response

    def command(self, name):
        from dsbeam_msgs.srv import Command
        return self.call(Command, name, Command.Request())

    def controller_mode(self, wanted, timeout=10.0, controller='controller'):
        """Wait until the diagnostics of ``controller`` (this namespace's) report ``wanted``."""
        return wait_for_controller_mode(self.node, self.executor, wanted, timeout, controller)

    def enable(self):
        """Enable the drives and wait until the controller takes goals (it saw the status)."""
        response = self.command('drive/enable')
        assert response.success, response.message
        assert self.controller_mode('HOLDING'), 'the controller did not see the drives enabled'

    def move(self, tip=None, direction=None, config=None, speed=1.0, duration=0.0):
        from dsbeam_msgs.srv import MoveTo
        request = MoveTo.Request()
        goal = request.goal
        # Python ints in float64 fields are mis-read by the message layer: always floats.
        tip = None if tip is None else [float(v) for v in tip]
        direction = None if direction is None else [float(v) for v in direction]
        config = None if config is None else [float(v) for v in config]
        if tip is not None:
            goal.type = 1
            goal.tip_target.position.x, goal.tip_target.position.y, \
                goal.tip_target.position.z = tip
            goal.tip_target.direction.x, goal.tip_target.direction.y, \
                goal.tip_target.direction.z = direction
        else:
            goal.type = 0
            goal.configuration.length = config[0]
            goal.configuration.a = list(config[1:3])
            goal.configuration.b = list(config[3:5])
        goal.speed_scaling, goal.duration = float(speed), float(duration)
        return self.call(MoveTo, 'controller/move_to', request)

    def tip(self):
        self.truth.clear()
        assert spin_until(self.executor, lambda: self.truth, 5.0)
        p = self.truth[-1].tip_pose.position
        return np.array([p.x, p.y, p.z])

    def racks(self):
        self.truth.clear()
        assert spin_until(self.executor, lambda: self.truth, 5.0)
        return np.array(self.truth[-1].rack_position)


def time_steps(commands):
    """The time [s] between consecutive commands by their stamps, shape (N - 1, 1)."""
    ns = np.array([c.header.stamp.sec * 1_000_000_000 + c.header.stamp.nanosec
                   for c in commands], dtype=np.int64)
    return (np.diff(ns) * 1e-9)[:, None]


@pytest.fixture
def stack(ros_context, request):
    # Parametrized indirectly by a test that runs with either loop (the node's default if not),
    # or with both nodes in one process (sim_arm, bringup --one-process).
    loop = getattr(request, 'param', None)
    if loop == 'one_process':
        s = Stack(ros_context, one_process=True)
    else:
        s = Stack(ros_context, controller_params=['loop:=%s' % loop] if loop else [])
    s.enable()
    yield s
    assert s.children.alive(), 'a node died during the test'
    s.close()


@pytest.mark.ros
@pytest.mark.parametrize('stack', ['thread', 'one_process'], indirect=True)
def test_move_to_tip_target_within_tolerance_in_the_planned_time(stack):
    target, direction = np.array([0.04, 0.0, 0.22]), [0.45, 0.0, 1.0]
    response = stack.move(tip=target, direction=direction)
    assert response.success and response.error_code == 0, response.message
    assert 0 < response.planned_duration < 5
    stack.spin_for(response.planned_duration + 0.15)
    assert np.linalg.norm(stack.tip() - target) < 1e-6


def _ns(stamp):
    return stamp.sec * 1_000_000_000 + stamp.nanosec


@pytest.mark.ros
@pytest.mark.parametrize('stack', ['thread', 'one_process'], indirect=True)
def test_arm_states_carry_the_stamp_of_the_racks_they_are_of(stack):
    """While the arm moves, each ArmState is stamped as the joint_states of its racks were.

    The simulator's ground truth with the stamp of the servo step it shows (joint_states of
    that step: the same racks to within an encoder count), the controller's estimate with the
    stamp of the feedback it was made from (exactly those racks), once per new feedback.
    """
    from dsbeam_control.kinematics import ArmGeometry
    from sensor_msgs.msg import JointState

    from dsbeam_msgs.msg import ArmState
    joints, estimates = [], []
    stack.node.create_subscription(JointState, 'joint_states', joints.append, 5000)
    stack.node.create_subscription(ArmState, 'controller/arm_state', estimates.append, 1000)
    stack.spin_for(0.5)
    stack.truth.clear()
    joints.clear()
    estimates.clear()
    response = stack.move(config=[0.26, 0.0, 6.0, 3.0, 0.0])
    assert response.success, response.message
    stack.spin_for(response.planned_duration + 0.3)
    feedback = {_ns(m.header.stamp): np.array(m.position) for m in joints}
    step = ArmGeometry.default().encoder_step
    for states, tolerance in ((stack.truth, 0.5 * step + 1e-12), (estimates, 0.0)):
        stamps = [_ns(s.header.stamp) for s in states]
        racks = [np.array(s.rack_position) for s in states]
        moving = [k for k in range(1, len(states)) if np.any(racks[k] != racks[k - 1])]
        assert len(moving) > 20, (len(states), len(moving))   # 50 Hz over a move of > 0.5 s
        # A state of the racks of this move (the first may be of racks before the
        # subscription's first joint_states) names its joint_states by its stamp.
        for k in moving[1:]:
            assert stamps[k] in feedback, (k, stamps[k])
            np.testing.assert_allclose(racks[k], feedback[stamps[k]], rtol=0, atol=tolerance)
    assert all(np.diff([_ns(s.header.stamp) for s in estimates]) > 0)   # no state twice


def _reliability(infos, node):
    """The reliability policy names of the endpoints of ``node`` among graph ``infos``."""
    return sorted(i.qos_profile.reliability.name for i in infos if i.node_name == node)


@pytest.mark.ros
def test_the_streams_are_read_best_effort_and_written_reliably(stack):
    """The nodes' own readers of the 250 Hz streams are best effort, every writer reliable.

    A reliable reader acknowledges each message, which woke both processes' middleware once
    per message (doc/performance.md); the writers stay reliable, so a reliable reader (this
    test's, a recorder's, ``ros2 topic echo``'s) still matches them and gets every message.
    """
    node = stack.node
    # Every endpoint asserted below, by (topic, kind, node): waited for until the test's node
    # has discovered each of them (endpoints are discovered one by one).
    wanted = {('rack_command', 'writers', 'controller'), ('joint_states', 'writers', 'sim_node'),
              ('drive_status', 'writers', 'sim_node'), ('rack_command', 'readers', 'sim_node'),
              ('rack_command', 'readers', 'controller'),
              ('joint_states', 'readers', 'controller'),
              ('drive_status', 'readers', 'controller'),
              ('rack_command', 'readers', 'controller_tester')}
    deadline = AwakeDeadline(10.0)
    while True:
        graph = {(topic, kind): infos for topic in ('rack_command', 'joint_states',
                                                    'drive_status')
                 for kind, infos in (('writers', node.get_publishers_info_by_topic(topic)),
                                     ('readers', node.get_subscriptions_info_by_topic(topic)))}
        found = {(t, k, i.node_name) for (t, k), infos in graph.items() for i in infos}
        if wanted <= found or deadline.expired():
            break
        time.sleep(0.05)
    assert wanted <= found, wanted - found
    assert _reliability(graph[('rack_command', 'writers')], 'controller') == ['RELIABLE']
    assert _reliability(graph[('joint_states', 'writers')], 'sim_node') == ['RELIABLE']
    assert _reliability(graph[('drive_status', 'writers')], 'sim_node') == ['RELIABLE']
    # The simulated drives' command reader; the controller's feedback reader and its read
    # back of its own command stream; the drives' status (state changes) stays reliable.
    assert _reliability(graph[('rack_command', 'readers')], 'sim_node') == ['BEST_EFFORT']
    assert _reliability(graph[('rack_command', 'readers')], 'controller') == ['BEST_EFFORT']
    assert _reliability(graph[('joint_states', 'readers')], 'controller') == ['BEST_EFFORT']
    assert _reliability(graph[('drive_status', 'readers')], 'controller') == ['RELIABLE']
    assert _reliability(graph[('rack_command', 'readers')], 'controller_tester') == ['RELIABLE']
    # A reliable reader takes the stream whole: the writer's sequence numbers one by one.
    from dsbeam_control.polled import PolledSubscription

    from dsbeam_msgs.msg import RackCommand
    reader = PolledSubscription(node, RackCommand, 'rack_command', 1000, raw=True)
    while not deadline.expired() and reader.subscription.get_publisher_count() < 1:
        time.sleep(0.05)
    sequences = []
    response = stack.move(config=[0.25, 0.0, 4.0, 0.0, 0.0])
    assert response.success, response.message
    stack.spin_for(response.planned_duration + 0.2)
    reader.take(lambda raw, info: sequences.append(info['publication_sequence_number']))
    assert len(sequences) > 100 and np.all(np.diff(sequences) == 1), sequences


@pytest.mark.ros
def test_invalid_goals_are_rejected_and_the_arm_does_not_move(stack):
    # Settle first: holding at the (quantised) measured racks moves them by < 1 encoder count.
    stack.spin_for(0.5)
    before = stack.racks()
    cases = [
        ({'tip': [0, 0, 0.5], 'direction': [0, 0, 1]}, -3, 'unreachable'),
        ({'tip': [0, 0, float('nan')], 'direction': [0, 0, 1]}, -1, 'finite'),
        ({'tip': [0, 0, 0.2], 'direction': [0, 0, 0]}, -1, 'non-zero'),
        ({'config': [0.6, 0, 0, 0, 0]}, -2, 'outside'),
        ({'config': [0.2, 99.0, 0, 0, 0]}, -2, 'bend too strong'),
        ({'config': [0.2, 0, 0, 0, 0], 'speed': 2.0}, -1, 'speed scaling'),
        ({'config': [0.3, 0, 0, 0, 0], 'duration': 0.01}, -2, 'shorter than'),
    ]
    for kwargs, code, text in cases:
        response = stack.move(**kwargs)
        assert not response.success and response.error_code == code, (kwargs, response.message)
        assert text in response.message, response.message
    from dsbeam_msgs.srv import ForwardKinematics
    fk = ForwardKinematics.Request(input=1, rack_position=[0.2] * 5)
    response = stack.call(ForwardKinematics, 'controller/forward_kinematics', fk)
    assert not response.success and 'shape (6,)' in response.message
    stack.spin_for(0.3)
    np.testing.assert_allclose(stack.racks(), before, atol=1e-12)


@pytest.mark.ros
def test_preemption_keeps_the_command_stream_continuous(stack):
    from dsbeam_control.kinematics import ArmGeometry
    g = ArmGeometry.default()
    assert stack.move(config=[0.3, 0, 0, 0, 0]).success
    stack.spin_for(0.4)
    stack.commands.clear()
    assert stack.move(config=[0.15, 0.0, 5.0, 0.0, 0.0]).success   # preempt mid-motion
    stack.spin_for(2.5)
    positions = np.array([c.position for c in stack.commands])
    velocities = np.array([c.velocity for c in stack.commands])
    accelerations = np.array([c.acceleration for c in stack.commands])
    assert len(positions) > 100
    dt = time_steps(stack.commands)
    # Continuity at the preemption and throughout: no jumps beyond the limits over the time
    # each command stands for (its stamp step; a late cycle advances by the time that passed).
    assert np.all(np.abs(np.diff(positions, axis=0)) <= g.rack_max_velocity * dt * 1.001)
    assert np.max(np.abs(velocities)) <= g.rack_max_velocity
    assert np.all(np.abs(np.diff(velocities, axis=0)) <= g.rack_max_acceleration * dt * 1.001)
    jerk = np.abs(np.diff(accelerations, axis=0)) / dt
    assert np.max(jerk) <= g.rack_max_jerk


def assert_stop_brakes_within_the_jerk_limit(stack):
    """Start a long move, stop it after 0.6 s: the stream brakes to rest within the limits."""
    from dsbeam_control.kinematics import ArmGeometry
    g = ArmGeometry.default()
    assert stack.move(config=[0.32, 0, 0, 0, 0]).success
    stack.spin_for(0.6)
    stack.commands.clear()
    assert stack.command('controller/stop').success
    stack.spin_for(0.6)
    velocities = np.array([c.velocity for c in stack.commands])
    accelerations = np.array([c.acceleration for c in stack.commands])
    assert np.max(np.abs(velocities[0])) > 1e-3          # it was moving
    np.testing.assert_allclose(velocities[-1], 0.0, atol=1e-12)
    jerk = np.abs(np.diff(accelerations, axis=0)) / time_steps(stack.commands)
    assert np.max(jerk) <= g.rack_max_jerk


@pytest.mark.ros
def test_stop_decelerates_to_a_hold(stack):
    assert_stop_brakes_within_the_jerk_limit(stack)
    held = stack.racks()
    stack.spin_for(0.3)
    np.testing.assert_allclose(stack.racks(), held, atol=1e-9)


@pytest.mark.ros
@pytest.mark.parametrize('stack', ['timer', 'thread', 'one_process'], indirect=True)
def test_follow_a_five_waypoint_trajectory_with_feedback(stack):
    from dsbeam_control.ros_msgs import duration_msg
    from rclpy.action import ActionClient

    from dsbeam_msgs.action import FollowTaskTrajectory
    from dsbeam_msgs.msg import TrajectoryWaypoint
    goal = FollowTaskTrajectory.Goal()
    points = [([0.02, 0.0, 0.21], [0.2, 0, 1]), ([0.04, 0.0, 0.22], [0.45, 0, 1]),
              ([0.0, -0.04, 0.22], [0, -0.4, 1]), ([-0.03, 0.0, 0.24], [-0.3, 0, 1]),
              ([0.0, 0.0, 0.25], [0, 0, 1])]
    for k, (p, d) in enumerate(points):
        w = TrajectoryWaypoint()
        w.goal.type = 1
        w.goal.tip_target.position.x, w.goal.tip_target.position.y, \
            w.goal.tip_target.position.z = (float(v) for v in p)
        w.goal.tip_target.direction.x, w.goal.tip_target.direction.y, \
            w.goal.tip_target.direction.z = (float(v) for v in d)
        w.time_from_start = duration_msg(1.2 * (k + 1))
        goal.waypoints.append(w)
    client = ActionClient(stack.node, FollowTaskTrajectory, 'controller/follow_trajectory')
    assert spin_until(stack.executor, client.server_is_ready, 10.0)
    feedback = []
    sent = client.send_goal_async(goal, feedback_callback=lambda m: feedback.append(m.feedback))
    assert spin_until(stack.executor, sent.done, 10.0) and sent.result().accepted
    result_future = sent.result().get_result_async()
    assert spin_until(stack.executor, result_future.done, 20.0)
    result = result_future.result().result
    assert result.error_code == 0, result.message
    assert result.final_tip_error < 1e-4
    assert len(feedback) > 20
    assert {f.current_waypoint for f in feedback} == set(range(5))
    assert max(f.progress for f in feedback) > 0.8
    assert np.linalg.norm(stack.tip() - points[-1][0]) < 1e-4
    # A trajectory whose times go backwards is rejected before any motion.
    bad = FollowTaskTrajectory.Goal(waypoints=[goal.waypoints[1], goal.waypoints[0]])
    sent = client.send_goal_async(bad)
    assert spin_until(stack.executor, sent.done, 10.0)
    result_future = sent.result().get_result_async()
    assert spin_until(stack.executor, result_future.done, 10.0)
    assert result_future.result().result.error_code == -1


@pytest.mark.ros
def test_lost_feedback_holds_and_reports(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray
    s = Stack(ros_context, controller_params=['feedback_timeout:=0.1'])
    try:
        s.enable()
        assert s.move(config=[0.3, 0, 0, 0, 0]).success
        s.spin_for(0.3)
        sim = s.children.children[0]
        os.killpg(sim.pid, __import__('signal').SIGINT)       # the simulator goes away
        sim.wait(timeout=10)
        s.commands.clear()
        s.spin_for(0.6)
        last = s.commands[-1]
        np.testing.assert_allclose(last.velocity, 0.0, atol=1e-12)
        np.testing.assert_allclose(s.commands[-2].position, last.position, atol=1e-15)
        diags = []
        s.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        assert spin_until(s.executor, lambda: diags, 5.0)
        assert 'no joint_states' in diags[-1].status[0].message
        response = s.move(config=[0.2, 0, 0, 0, 0])
        assert not response.success and response.error_code == -10
        assert s.children.children[1].poll() is None   # the controller is still up
    finally:
        s.close()


@pytest.mark.ros
@pytest.mark.parametrize('rate', [50.0, 1000.0])
def test_control_rates_at_the_ends_of_the_range(ros_context, rate):
    s = Stack(ros_context, controller_params=['rate:=%.1f' % rate])
    try:
        s.enable()
        target = [0.25, 0.0, 3.0, 0.0, 0.0]
        response = s.move(config=target)
        assert response.success, response.message
        s.commands.clear()
        start = time.monotonic()
        from dsbeam_control.controller.core import MAX_ADVANCE_PERIODS
        from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
        expected = rack_lengths_exact(ArmGeometry.default(), target)
        # A cycle advances the trajectory by the time that passed (up to a few periods): late
        # cycles keep the planned timing, a stall slows the motion, so wait for the arm (in
        # awake time: a stall of the machine is no one's fault).
        reached, deadline = False, AwakeDeadline(3 * response.planned_duration + 2.0)
        while not (reached or deadline.expired()):
            s.spin_for(0.1)
            # Within a tenth of an encoder count: the servo model settles to about 2e-7 m.
            reached = np.max(np.abs(s.racks() - expected)) < 7.7e-7
        elapsed = time.monotonic() - start
        if not reached:
            from diagnostic_msgs.msg import DiagnosticArray
            diags = []
            s.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
            spin_until(s.executor, lambda: diags, 3.0)
            pytest.fail('not reached in %.2f s (planned %.2f s): %s' % (
                elapsed, response.planned_duration,
                diags[-1].status[0].message if diags else 'no diagnostics'))
        # The stream stays within the rack velocity limit at every rate, over the time each
        # command stands for, and a command moves a rack at most MAX_ADVANCE_PERIODS periods
        # at the limit (timing itself is measured by the controller benchmark, not here).
        positions = np.array([c.position for c in s.commands])
        assert len(positions) > 10
        steps = np.abs(np.diff(positions, axis=0))
        assert np.all(steps <= 0.05 * time_steps(s.commands) * 1.001)
        assert np.max(steps) <= 0.05 * MAX_ADVANCE_PERIODS / rate * 1.001
    finally:
        s.close()


@pytest.mark.ros
@pytest.mark.parametrize('loop', ['thread', 'timer'])
def test_either_loop_moves_stops_and_reports(ros_context, loop):
    # loop:=thread (the default): the cycle on a thread of its own, the callbacks (goals,
    # feedback, the action) sharing the core with it under the callback lock; loop:=timer:
    # the cycle from an rclpy timer on the executor.
    from diagnostic_msgs.msg import DiagnosticArray
    s = Stack(ros_context, controller_params=['rate:=500.0', 'loop:=%s' % loop])
    try:
        s.enable()
        target, direction = np.array([0.04, 0.0, 0.22]), [0.45, 0.0, 1.0]
        response = s.move(tip=target, direction=direction)
        assert response.success, response.message
        # The motion ends when the controller holds: a cycle more than 3 periods late (6 ms
        # at 500 Hz, a loaded machine) slows it by design, so the planned time is no deadline.
        s.spin_for(response.planned_duration)
        assert s.controller_mode('HOLDING', 10.0)
        s.spin_for(0.15)                                   # the servos settle (10 ms lag)
        assert np.linalg.norm(s.tip() - target) < 1e-6
        assert_stop_brakes_within_the_jerk_limit(s)
        diags = []
        s.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        assert spin_until(s.executor, lambda: any(
            d.status[0].name.startswith('/controller') for d in diags), 5.0)
        values = {v.key: v.value for d in diags for v in d.status[0].values
                  if d.status[0].name.startswith('/controller')}
        assert values['loop'] == loop and int(values['callback_errors']) == 0
        if loop == 'thread':     # the loop's own profile, and how it is scheduled
            assert float(values['late_p99_s']) >= 0.0 and float(values['lock_wait_p99_s']) >= 0
            assert values['loop_scheduling'].startswith(('SCHED_FIFO 50', 'normal'))
    finally:
        s.close()


@pytest.mark.ros
def test_cli_move_state_stop(stack):
    dsbeam = shutil.which('dsbeam')
    assert dsbeam, 'run through ros2_ws/run test'

    def cli(*argv):
        proc = subprocess.run([dsbeam, *argv], capture_output=True, text=True, timeout=60)
        return proc.returncode, json.loads(proc.stdout.strip().splitlines()[-1])
    code, out = cli('move', '--tip', '0.03', '0', '0.22', '--direction', '0.3', '0', '1')
    # Reached is decided at the racks (3 counts by default); the tip error beside it is the
    # controller's estimate from quantised encoders: one count on one rack moves the tip by
    # about 0.1 mm here, so 1 mm bounds three counts on every rack.
    assert code == 0 and out['success'] and out['rack_error_counts'] <= 3, out
    assert out['tip_error'] < 1e-3 and 'goal reached' in out['message'], out
    np.testing.assert_allclose(out['target_tip'], [0.03, 0, 0.22], atol=1e-6)
    code, out = cli('state')
    assert code == 0 and {'length', 'a', 'b', 'tip', 'residual', 'tier'} <= set(out)
    assert np.linalg.norm(np.array(out['tip']['position']) - [0.03, 0, 0.22]) < 1e-3
    code, out = cli('move', '--length', '0.9', '--a', '0', '0', '--b', '0', '0')
    assert code == 1 and not out['success'] and 'outside' in out['message']
    code, out = cli('stop')
    assert code == 0 and out['success']
    code, out = cli('scene', 'load', os.path.join(os.path.dirname(HERE), 'dsbeam_sim_node',
                                                  'scenes', 'mid_span_push.yaml'))
    assert code == 0 and out['tier'] == 'statics_rigid'


@pytest.mark.ros
def test_a_move_slowed_by_a_starved_loop_says_why(stack):
    # The controller gets 10 ms of every 100 (SIGSTOP for the rest): its late cycles advance
    # the motion by 3 periods at most, so the move falls behind its plan; the answer must say
    # that, with the loop's rate, and diagnostics must warn meanwhile.
    import signal
    import threading

    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from ros_helpers import controller_diagnostic_name
    name, warnings = controller_diagnostic_name(stack.node), []
    stack.node.create_subscription(DiagnosticArray, 'diagnostics', lambda msg: warnings.extend(
        s.message for s in msg.status
        if s.name == name and s.level == DiagnosticStatus.WARN), 50)
    pid = stack.children.children[stack.children.names.index('controller')].pid
    done = threading.Event()

    def starve():
        while not done.is_set():
            os.kill(pid, signal.SIGSTOP)
            done.wait(0.09)
            os.kill(pid, signal.SIGCONT)
            done.wait(0.01)
    thread = threading.Thread(target=starve, daemon=True)
    seen = len(stack.commands)
    # The command's 5 s are for finding move_to (2 to 3.3 s were measured here for a new
    # process) and then beyond the plan of about 2.2 s; the move, starved from its first moving
    # command on, advances some 20 ms of every 100 and needs about 11 s.
    proc = subprocess.Popen([shutil.which('dsbeam'), 'move', '--length', '0.3', '--a', '0',
                             '0', '--b', '0', '0', '--timeout', '5'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert spin_until(stack.executor, lambda: proc.poll() is not None or any(
            any(c.velocity) for c in stack.commands[seen:]), 30.0)
        thread.start()
        assert spin_until(stack.executor, lambda: proc.poll() is not None, 60.0)
    finally:
        done.set()
        if thread.is_alive():
            thread.join(timeout=5.0)
        os.kill(pid, signal.SIGCONT)
    out = json.loads(proc.stdout.read().strip().splitlines()[-1])
    assert proc.returncode == 1 and not out['success'] and out['error_code'] == -6, out
    assert 'the control loop ran at' in out['message'] and 'slowed' in out['message'], out
    loop = out['loop']
    assert loop['recent_rate_hz'] < 0.8 * loop['configured_rate_hz'], loop
    assert loop['motion_time_lost_s'] > 0.5, loop       # of about 7 s at 80 % lost
    assert any('control loop runs at' in w for w in warnings), warnings


@pytest.mark.ros
def test_streaming_target_home_and_tracking_abort(ros_context, tmp_path):
    from dsbeam_msgs.msg import TaskGoal
    s = Stack(ros_context, controller_params=['target_timeout:=0.5'])
    try:
        s.enable()
        pub = s.node.create_publisher(TaskGoal, 'controller/target', 10)
        goal = TaskGoal(type=0)
        goal.configuration.length = 0.24
        goal.configuration.a = [0.0, 2.0]
        goal.speed_scaling = 1.0
        from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
        g = ArmGeometry.default()
        want = rack_lengths_exact(g, [0.24, 0, 2.0, 0, 0])
        # Discovery, then about a second of motion: 6 s of awake time was not always enough
        # on a slow machine (the streamed target still on its way); what is tested is that
        # the stream gets there, not how fast the machine is.
        deadline = AwakeDeadline(15.0)
        while not deadline.expired() and np.max(np.abs(s.racks() - want)) > 7.7e-7:
            for _ in range(4):              # latest wins: the same target, streamed
                pub.publish(goal)
                s.spin_for(0.05)
        np.testing.assert_allclose(s.racks(), want, atol=7.7e-7)
        # The stream has ended; a streamed target the controller takes after the home request
        # (a loaded machine delays them) is newer and wins (PREEMPTED, as it should): home is
        # asked once the stream's last target is planned and held, again if one still came.
        assert s.controller_mode('HOLDING', 20.0)
        s.spin_for(0.5)
        response = s.command('controller/home')
        if response.error_code == ErrorCode.PREEMPTED:    # by a late streamed target
            assert s.controller_mode('HOLDING', 20.0)
            response = s.command('controller/home')
        assert response.success, response.message
        s.spin_for(2.5)
        np.testing.assert_allclose(s.racks(), rack_lengths_exact(g, [0.2, 0, 0, 0, 0]),
                                   atol=7.7e-7)
        # The follow command of the CLI, from a YAML file.
        trajectory = tmp_path / 'trajectory.yaml'
        trajectory.write_text('waypoints:\n'
                              '  - {time: 1.0, length: 0.22, a: [0, 1.0], b: [0, 0]}\n'
                              '  - {time: 2.0, tip: [0.0, 0.0, 0.21], direction: [0, 0, 1]}\n')
        proc = subprocess.run([shutil.which('dsbeam'), 'follow', str(trajectory)],
                              capture_output=True, text=True, timeout=60)
        out = json.loads(proc.stdout.strip().splitlines()[-1])
        assert proc.returncode == 0 and out['success'], out
    finally:
        s.close()


@pytest.mark.ros
def test_tracking_error_aborts_with_a_reason(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray
    # A tolerance below the servo lag: the first motion must abort and brake to a hold.
    s = Stack(ros_context, controller_params=['tracking_tolerance:=1e-06'])
    try:
        s.enable()
        assert s.move(config=[0.3, 0, 0, 0, 0]).success
        s.spin_for(1.5)
        diags = []
        s.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        assert spin_until(s.executor, lambda: diags, 5.0)
        assert 'tracking error' in diags[-1].status[0].message
        assert s.racks()[0] < 0.25          # it stopped well short of the goal
    finally:
        s.close()


@pytest.mark.ros
def test_bad_parameter_values_are_refused_with_a_reason(stack):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    def set_param(node, name, value):
        if isinstance(value, str):
            pv = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        request = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        return stack.call(SetParameters, '/%s/set_parameters' % node, request).results[0]

    refused = set_param('controller', 'interpolation', 'spline')
    assert not refused.successful and 'task, rack' in refused.reason
    refused = set_param('controller', 'ik_tier', 'fastest')
    assert not refused.successful and 'exact_3d' in refused.reason
    refused = set_param('controller', 'max_velocity', 1.0)      # above the arm's limit
    assert not refused.successful and refused.reason
    refused = set_param('controller', 'rate', 500.0)            # read at start-up only
    assert not refused.successful and 'read-only' in refused.reason.lower()
    refused = set_param('sim_node', 'servo_lag', 0.5)
    assert not refused.successful
    accepted = set_param('controller', 'interpolation', 'rack')
    assert accepted.successful
    # (Each writable parameter's effect: tests/test_runtime_parameters.py.)
    # The controller still moves with the new setting.
    response = stack.move(config=[0.22, 0, 1.0, 0, 0])
    assert response.success, response.message


@pytest.mark.ros
def test_the_one_process_arm_is_the_two_nodes_each_with_its_own_parameters(ros_context):
    """sim_arm (bringup --one-process): both nodes in one process, as they are apart.

    Their names in the stack's namespace, each its own value of a parameter both declare
    (``rate``) and of its own ones, a goal reached, and a clean exit of the whole process on
    the stop signal.
    """
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    from rcl_interfaces.srv import GetParameters
    stack = Stack(ros_context, controller_params=['rate:=200.0'],
                  driver_params=[LOADED_WATCHDOG, 'rate:=300.0'], namespace='/solo',
                  one_process=True)
    try:
        assert stack.children.names == ['sim_arm']
        wanted = {('sim_node', '/solo'), ('controller', '/solo')}
        assert spin_until(stack.executor, lambda: wanted <= set(
            stack.node.get_node_names_and_namespaces()), 20.0)

        def value(node, name):
            answer = stack.call(GetParameters, node + '/get_parameters',
                                GetParameters.Request(names=[name]))
            return answer.values[0].double_value
        assert value('sim_node', 'rate') == 300.0 and value('controller', 'rate') == 200.0
        assert value('sim_node', 'watchdog_timeout') == 3.0
        assert value('controller', 'tracking_tolerance') == 0.01
        stack.enable()
        goal = [0.25, 0.0, 2.0, 0.0, 0.0]
        response = stack.move(config=goal)
        assert response.success, response.message
        stack.spin_for(response.planned_duration + 0.3)
        g = ArmGeometry.default()
        np.testing.assert_allclose(stack.racks(), rack_lengths_exact(g, goal),
                                   atol=2 * g.encoder_step)
        assert stack.children.alive()
    finally:
        stack.close()
    assert stack.children.children[0].returncode == 0
