"""Refusals, hostile clients and faults across processes: every one ends in a safe hold.

Raw rclpy clients (no CLI in between) send what a broken or hostile client sends; the nodes
answer at once with the reason, never move the arm for it, and stay up with their last good
state. Faults (kill -9 of a node, a drive fault) end in a hold and a clean resume.
"""

import os
import signal
import subprocess
import time

import numpy as np
import pytest
from ros_helpers import RACKS, run_cli, spin_until
from test_controller import Stack

STEP = 2 * np.pi * 0.005 / 4096     # one encoder count of the default arm [m]


def _goal(config=None, tip=None, direction=None, speed=1.0, duration=0.0):
    from dsbeam_msgs.msg import TaskGoal
    goal = TaskGoal()
    if config is not None:
        goal.type = 0
        goal.configuration.length = float(config[0])
        goal.configuration.a = [float(v) for v in config[1:3]]
        goal.configuration.b = [float(v) for v in config[3:5]]
    else:
        goal.type = 1
        p, d = goal.tip_target.position, goal.tip_target.direction
        p.x, p.y, p.z = (float(v) for v in tip)
        d.x, d.y, d.z = (float(v) for v in direction)
    goal.speed_scaling, goal.duration = float(speed), float(duration)
    return goal


def _move(s, goal, timeout=15.0, resend=3.0):
    from dsbeam_msgs.srv import MoveTo
    return s.call(MoveTo, 'controller/move_to', MoveTo.Request(goal=goal), timeout, resend)


def _send_follow(s, waypoints, feedback=None, timeout=30.0, **fields):
    """Send a follow goal of (goal, time) pairs; return its accepted goal handle."""
    from dsbeam_control.ros_msgs import duration_msg
    from rclpy.action import ActionClient

    from dsbeam_msgs.action import FollowTaskTrajectory
    from dsbeam_msgs.msg import TrajectoryWaypoint
    goal = FollowTaskTrajectory.Goal(**fields)
    for g, t in waypoints:
        goal.waypoints.append(TrajectoryWaypoint(goal=g, time_from_start=duration_msg(t)))
    client = ActionClient(s.node, FollowTaskTrajectory, 'controller/follow_trajectory')
    assert spin_until(s.executor, client.server_is_ready, 10.0)
    sent = client.send_goal_async(goal, feedback_callback=feedback)
    assert spin_until(s.executor, sent.done, timeout) and sent.result().accepted
    return sent.result()


def _follow(s, waypoints, timeout=30.0, **fields):
    """Send a follow goal of (goal, time) pairs; return the result."""
    future = _send_follow(s, waypoints, None, timeout, **fields).get_result_async()
    assert spin_until(s.executor, future.done, timeout)
    return future.result().result


def _moved_and_watched(s):
    """Enable, make one small move, settle; return the list that drive statuses go into."""
    from dsbeam_msgs.msg import DriveStatus
    s.enable()
    assert _move(s, _goal(config=[0.22, 0, 0, 0, 0])).success
    s.spin_for(1.5)
    status = []
    s.node.create_subscription(DriveStatus, 'drive_status', status.append, 50)
    return status


def _held(s, seconds):
    """The truth racks now and after ``seconds``: the largest change [m]."""
    before = s.racks()
    s.spin_for(seconds)
    return float(np.max(np.abs(s.racks() - before)))


@pytest.mark.ros
def test_goals_need_enabled_drives_and_enabling_holds_where_the_arm_is(ros_context):
    from dsbeam_msgs.msg import TaskGoal
    s = Stack(ros_context)
    try:
        assert s.controller_mode('DRIVES_OFF'), 'the controller must see the drives disabled'
        # Refused at once with the reason and what to do: service, action and stream alike.
        t0 = time.monotonic()
        response = _move(s, _goal(config=[0.3, 0, 0, 0, 0]))
        # (disabled, or no status yet if the controller has not heard from the simulator)
        assert not response.success and response.error_code == -4
        assert 'enable' in response.message, response.message
        assert time.monotonic() - t0 < 10.0    # an answer, not a time-out (15 s here)
        result = _follow(s, [(_goal(config=[0.25, 0, 0, 0, 0]), 2.0)])
        assert result.error_code == -4 and 'enable' in result.message
        start = s.racks()
        publisher = s.node.create_publisher(TaskGoal, 'controller/target', 10)
        for _ in range(20):
            publisher.publish(_goal(config=[0.3, 0, 0, 0, 0]))
            s.spin_for(0.02)
        s.spin_for(0.5)
        assert np.max(np.abs(s.racks() - start)) <= STEP
        # While disabled the command stream follows the measured racks: no stale set-point.
        s.commands.clear()
        s.spin_for(0.3)
        assert s.commands and np.max(np.abs(np.array(s.commands[-1].position) - start)) <= STEP
        s.enable()
        assert _held(s, 1.0) <= 2 * STEP
        assert _move(s, _goal(config=[0.22, 0, 1.0, 0, 0])).success
        # Disabling mid-motion aborts the goal; enabling again does not jump to the old path.
        s.spin_for(0.3)
        assert s.command('drive/disable').success
        assert s.controller_mode('DRIVES_OFF')
        s.spin_for(0.5)                  # the servos brake to rest within their limits
        stopped = s.racks()
        s.enable()
        s.spin_for(1.0)
        assert np.max(np.abs(s.racks() - stopped)) <= 2 * STEP
        assert s.children.alive()
    finally:
        s.close()


@pytest.mark.ros
def test_absurd_requests_are_refused_and_the_controller_stays_up(ros_context):
    from dsbeam_msgs.srv import ForwardKinematics, InverseKinematics
    s = Stack(ros_context)
    try:
        s.enable()
        start = s.racks()
        cases = [
            (_goal(config=[0.3, 0, 0, 0, 0], duration=9000.0), 'duration must be in'),
            # Beyond what a ROS duration holds: refused before any trajectory or message.
            (_goal(config=[0.3, 0, 0, 0, 0], duration=1e300), 'duration must be in'),
            (_goal(config=[0.3, 0, 0, 0, 0], speed=1e-4), 'speed scaling must be in'),
            (_goal(config=[0.3, 0, 0, 0, 0], speed=-1.0), 'speed scaling must be in'),
            (_goal(config=[0.3, 1e300, 0, 0, 0]), 'bend too strong'),
            (_goal(config=[float('nan'), 0, 0, 0, 0]), 'finite'),
            (_goal(tip=[0.0, 0.0, 0.2], direction=[0.0, 0.0, 0.0]), 'non-zero'),
            (_goal(tip=[1e300, 0.0, 0.2], direction=[0.0, 0.0, 1.0]), 'unreachable'),
        ]
        for goal, reason in cases:
            response = _move(s, goal)
            assert not response.success and response.error_code in (-1, -2, -3), reason
            assert reason in response.message, (reason, response.message)
        for index in (0, 4):
            racks = [0.2] * 6
            racks[index] = 1e300
            request = ForwardKinematics.Request(input=1, rack_position=racks)
            response = s.call(ForwardKinematics, 'controller/forward_kinematics', request)
            assert not response.success and 'outside the range any rack' in response.message
        # A direction of 1e300s is the direction (1, 1, 1), not an overflow to zero.
        from dsbeam_control.kinematics import ArmGeometry, make_tier
        from dsbeam_control.ros_msgs import configuration_vector
        request = InverseKinematics.Request()
        request.target.position.z = 0.25
        request.target.direction.x = request.target.direction.y = 1e300
        request.target.direction.z = 1e300
        response = s.call(InverseKinematics, 'controller/inverse_kinematics', request)
        rotation = make_tier('exact_3d').tip_pose(ArmGeometry.default(), configuration_vector(
            response.configuration))[1]
        if response.converged:
            assert rotation[:, 2] @ np.ones(3) / np.sqrt(3) > 1 - 1e-6
        else:
            assert response.error_code == -3 and response.direction_error > 1e-7
        # Trajectories: bad tolerances, too many waypoints, times beyond max_duration.
        good = _goal(config=[0.22, 0, 0, 0, 0])
        for fields, waypoints, reason in (
                ({'goal_tip_tolerance': float('nan')}, [(good, 2.0)], 'goal_tip_tolerance'),
                ({'goal_time_tolerance': -1.0}, [(good, 2.0)], 'goal_time_tolerance'),
                ({}, [(good, 9000.0)], 'max_duration'),
                ({}, [(good, 0.01 * (k + 1)) for k in range(5000)], 'max_waypoints'),
                ({}, [], '1 to 1000 waypoints'),
                ({'speed_scaling': 1e-4}, [(good, 2.0)], 'speed scaling')):
            result = _follow(s, waypoints, **fields)
            assert result.error_code == -1 and reason in result.message, result.message
        assert np.max(np.abs(s.racks() - start)) <= 2 * STEP      # nothing moved
        assert s.children.alive()
        assert _move(s, _goal(config=[0.22, 0, 1.0, 0, 0])).success   # and it still works
    finally:
        s.close()


@pytest.mark.ros
def test_a_long_trajectory_check_does_not_stall_the_command_stream(ros_context):
    s = Stack(ros_context)
    try:
        status = _moved_and_watched(s)
        # 1000 tip waypoints: each needs inverse kinematics before any motion. The check hands
        # the thread back to the control loop, so the drives' watchdog never trips meanwhile.
        waypoints = [(_goal(tip=[0.002 * np.sin(k / 50), 0.0, 0.2], direction=[0, 0, 1]),
                      0.5 * (k + 1)) for k in range(1000)]
        feedback = []
        handle = _send_follow(s, waypoints, feedback.append)
        result = handle.get_result_async()
        assert spin_until(s.executor, lambda: feedback or result.done(), 120.0), 'no end'
        assert not result.done(), result.result().result.message   # checked, then moving
        assert not any(m.watchdog_tripped for m in status)
        cancel = handle.cancel_goal_async()
        assert spin_until(s.executor, cancel.done, 10.0)
        assert s.children.alive()
    finally:
        s.close()


@pytest.mark.ros
def test_slow_inverse_kinematics_runs_beside_the_control_loop(ros_context):
    from dsbeam_msgs.srv import InverseKinematics
    # The disk-chain tier: an unreachable tip target tries every fallback start, about 9 s of
    # solving here, nine times the test stack's watchdog; the command stream goes on meanwhile.
    s = Stack(ros_context, controller_params=['ik_tier:=disk_chain'])
    try:
        status = _moved_and_watched(s)
        # (one request: a slow answer is not a lost one)
        response = _move(s, _goal(tip=[0.3, 0.3, 0.0], direction=[1, 0, 0]), timeout=120.0,
                         resend=120.0)
        assert not response.success and response.error_code == -3
        s.spin_for(0.3)
        assert status and not any(m.watchdog_tripped for m in status)
        # A burst of slow requests: four wait for the solver, the rest are refused at once.
        client = s.node.create_client(InverseKinematics, 'controller/inverse_kinematics')
        assert spin_until(s.executor, client.service_is_ready, 10.0)
        request = InverseKinematics.Request(tier='exact_3d')
        request.target.position.x = request.target.position.y = 0.3
        request.target.direction.x = 1.0
        futures = [client.call_async(request) for _ in range(8)]
        assert spin_until(s.executor, lambda: all(f.done() for f in futures), 60.0)
        codes = sorted(f.result().error_code for f in futures)
        assert codes.count(-12) >= 3 and codes.count(-3) >= 1, codes
        assert 'try again' in next(f.result().message for f in futures
                                   if f.result().error_code == -12)
        assert not any(m.watchdog_tripped for m in status)
        assert s.children.alive()
    finally:
        s.close()


@pytest.mark.ros
def test_hostile_rack_commands_from_a_second_publisher(ros_context):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact

    from dsbeam_msgs.msg import DriveStatus, RackCommand
    s = Stack(ros_context)
    try:
        s.enable()
        g = ArmGeometry.default()
        status = []
        s.node.create_subscription(DriveStatus, 'drive_status', status.append, 50)
        rogue = s.node.create_publisher(RackCommand, 'rack_command', 10)
        # The drives report a second command source on every status.
        assert spin_until(s.executor, lambda: status and '2 publishers' in status[-1].message,
                          10.0)
        start = s.racks()
        far = rack_lengths_exact(g, [0.3, 0, 0, 0, 0])     # valid, but 100 mm away
        bad = []
        for i in range(6):
            q = start.copy()
            q[i] = 1e300
            bad.append(q)
        bad += [np.full(6, np.nan), far]
        t_end = time.monotonic() + 1.5
        k = 0
        while time.monotonic() < t_end:                   # a flood at about 2.5 kHz
            q = bad[k % len(bad)]
            rogue.publish(RackCommand(name=list(RACKS), position=[float(v) for v in q]))
            k += 1
            if k % 10 == 0:
                s.executor.spin_once(timeout_sec=0.0)
        assert k > 500
        s.spin_for(0.5)
        assert np.max(np.abs(s.racks() - start)) <= 2 * STEP
        assert s.children.alive()
        # While the flood interleaved with its stream, the controller held and refused goals
        # (two command sources); once it ends, it is in command again.
        assert s.controller_mode('HOLDING', 10.0)
        assert _move(s, _goal(config=[0.22, 0, 1.0, 0, 0])).success   # still in command
    finally:
        s.close()


@pytest.mark.ros
def test_hostile_scenes_are_refused_and_the_running_scene_stays(ros_context, tmp_path):
    from dsbeam_msgs.srv import LoadScene
    s = Stack(ros_context)
    try:
        deep = tmp_path / 'deep.yaml'
        deep.write_text('loads: ' + '[' * 5000 + ']' * 5000)
        binary = tmp_path / 'binary.yaml'
        binary.write_bytes(b'name: \xff\xfe')
        cases = [{'scene_file': '/dev/zero'}, {'scene_file': str(tmp_path)},
                 {'scene_file': str(deep)}, {'scene_file': str(binary)},
                 {'scene_yaml': '{1: 2, name: x}'}, {'scene_yaml': 'contact_stiffness: ' +
                                                     '9' * 400},
                 {'scene_yaml': 'obstacles: [{type: [sphere], center: [0, 0, 0], radius: 1}]'},
                 {'scene_yaml': 'name: x\n' + '#' * (2 << 20)}]
        for fields in cases:
            response = s.call(LoadScene, 'sim_node/load_scene', LoadScene.Request(**fields))
            assert not response.success and response.error_code == -11, response.message
            assert 'the running scene "free space" stays' in response.message
        assert s.children.alive()
        response = s.call(LoadScene, 'sim_node/load_scene',
                          LoadScene.Request(scene_yaml='name: ok\nloads: [{s: 0.1, force: '
                                            '[0.1, 0, 0]}]'))
        assert response.success and response.tier == 'statics_rigid'
    finally:
        s.close()


@pytest.mark.ros
def test_a_fresh_simulators_first_command_may_be_absurd(child_process):
    from dsbeam_control.bringup import executable
    sim = child_process([executable('dsbeam_sim_node', 'sim_node')])
    import rclpy
    from rclpy.context import Context
    from ros_helpers import DriveClient
    context = Context()
    rclpy.init(context=context)
    client = DriveClient(context)
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0)
        assert client.command('enable').success
        start = client.racks()
        client.send([1e300] + [0.2] * 5)
        client.send([0.2] * 5 + [1e300])
        client.spin_for(0.5)
        np.testing.assert_allclose(client.racks(), start, atol=1e-12)
        assert sim.proc.poll() is None
    finally:
        client.executor.shutdown()
        client.node.destroy_node()
        context.try_shutdown()


@pytest.mark.ros
def test_kill_9_of_the_simulator_mid_motion_holds_and_resumes_without_a_jump(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray
    from dsbeam_control.bringup import executable, share
    s = Stack(ros_context)
    sim2 = None
    try:
        s.enable()
        assert _move(s, _goal(config=[0.3, 0, 2.0, 0, 0])).success
        s.spin_for(0.5)
        sim = s.children.children[0]
        os.killpg(sim.pid, signal.SIGKILL)
        sim.wait(timeout=10)
        # The controller holds once the feedback timeout (1 s) ran out: wait for it, not for
        # the wall clock (a loaded machine is late by a cycle or more).
        assert s.controller_mode('FEEDBACK_LOST', timeout=10.0)
        s.spin_for(0.2)
        s.commands.clear()
        s.spin_for(0.5)
        held = np.array(s.commands[-1].position)
        assert all(np.array_equal(c.position, held) for c in s.commands)
        diags = []
        s.node.create_subscription(DiagnosticArray, 'diagnostics', diags.append, 10)
        assert spin_until(s.executor, lambda: diags, 5.0)
        status = diags[-1].status[0]
        assert 'no joint_states' in status.message and status.level == status.WARN
        response = _move(s, _goal(config=[0.2, 0, 0, 0, 0]))
        assert not response.success and response.error_code == -10
        # A new simulator starts straight at 0.2 m: the controller resumes from there.
        sim2 = subprocess.Popen([executable('dsbeam_sim_node', 'sim_node'), '--ros-args',
                                 '--params-file', share('dsbeam_sim_node', 'config',
                                                        'sim_node.yaml')],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
        assert s.controller_mode('DRIVES_OFF', timeout=20.0)
        s.commands.clear()
        s.spin_for(0.3)
        fresh = s.racks()
        assert np.max(np.abs(np.array(s.commands[-1].position) - fresh)) <= STEP
        s.enable()
        assert _held(s, 1.0) <= 2 * STEP
    finally:
        if sim2 is not None and sim2.poll() is None:
            os.killpg(sim2.pid, signal.SIGINT)
            try:
                sim2.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.killpg(sim2.pid, signal.SIGKILL)
        s.close()


@pytest.mark.ros
def test_kill_9_of_the_controller_mid_motion_brakes_the_racks(ros_context):
    from dsbeam_msgs.msg import DriveStatus
    s = Stack(ros_context, driver_params=('watchdog_timeout:=1.0',))   # the bound below
    try:
        s.enable()
        status = []
        s.node.create_subscription(DriveStatus, 'drive_status', status.append, 50)
        assert _move(s, _goal(config=[0.34, 0, 0, 0, 0], speed=1.0)).success
        s.spin_for(1.0)                  # at full rack speed by now
        controller = s.children.children[s.children.names.index('controller')]
        s.commands.clear()
        s.spin_for(0.1)
        killed_at = time.time_ns()
        os.killpg(controller.pid, signal.SIGKILL)
        controller.wait(timeout=10)
        s.spin_for(0.2)
        last = np.array(s.commands[-1].position)
        # What is tested is the drive's judgement, not when this process reads it: the drive
        # trips once no command came for its watchdog time (judged from the last command it
        # took: its message says how long), and holds. A CI run once read "following" at a
        # fixed 1.7 s; benchmarks/kill_probe.py (beside two busy loops) finds the drive judging
        # on time and its status seen within a millisecond of that.
        assert spin_until(s.executor, lambda: any(m.watchdog_tripped for m in status), 10.0), (
            'the drives never reported the watchdog')
        tripped = next(m for m in status if m.watchdog_tripped)
        since_kill = (tripped.header.stamp.sec * 10**9 + tripped.header.stamp.nanosec
                      - killed_at) * 1e-9
        silent = float(tripped.message.split('no rack command for ')[1].split(' s')[0])
        # Judged by the first tick after the timeout that is no stall (servo.STALL, 0.1 s).
        assert tripped.state == 2 and 1.0 <= silent <= 1.0 + 0.1, (tripped.message, since_kill)
        s.spin_for(0.3)
        racks = s.racks()
        s.spin_for(0.5)
        assert np.max(np.abs(s.racks() - racks)) <= STEP          # held
        # After the last command the racks travel at most the time the drive was without one
        # (its watchdog judgement) at the speed limit, plus the braking distance (v^2 / 2a)
        # and the servo lag.
        v, a, lag = 0.05, 0.5, 0.01
        bound = v * (silent + lag) + v * v / (2 * a) + 2 * STEP
        travel = float(np.max(np.abs(racks - last)))
        assert travel <= bound, (travel, bound)
    finally:
        s.close()


def _start(argv):
    return subprocess.run(argv, capture_output=True, text=True, timeout=60)


@pytest.mark.ros
@pytest.mark.parametrize('package, node, argument, reason', [
    ('dsbeam_control', 'controller', 'interpolation:=spline', 'interpolation'),
    ('dsbeam_control', 'controller', 'ik_tier:=fastest', 'ik_tier'),
    ('dsbeam_control', 'controller', 'rate:=5000.0', 'rate'),
    ('dsbeam_control', 'controller', 'rate:=fast', 'rate'),
    ('dsbeam_control', 'controller', 'loop:=fiber', 'loop'),
    ('dsbeam_control', 'controller', 'loop_priority:=100', 'loop_priority'),
    ('dsbeam_sim_node', 'sim_node', 'rate:=-3', 'rate'),
    ('dsbeam_control', 'can_driver', 'mode:=turbo', 'mode'),
])
def test_bad_start_up_values_end_in_one_line(package, node, argument, reason):
    from dsbeam_control.bringup import executable
    proc = _start([executable(package, node), '--ros-args', '-p', argument])
    assert proc.returncode != 0
    assert 'Traceback' not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and reason in lines[0] and node in lines[0], proc.stderr


@pytest.mark.ros
def test_an_integer_for_a_double_parameter_is_that_double(ros_context):
    s = Stack(ros_context, controller_params=['rate:=500', 'max_jerk:=5'])
    try:
        s.enable()
        assert _move(s, _goal(config=[0.22, 0, 0, 0, 0])).success
        s.spin_for(1.0)
        assert s.children.alive()
    finally:
        s.close()


@pytest.mark.ros
def test_sigint_under_a_command_flood_ends_cleanly(ros_context):
    import rclpy
    from dsbeam_control.bringup import executable

    from dsbeam_msgs.msg import RackCommand
    sim = subprocess.Popen([executable('dsbeam_sim_node', 'sim_node')], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, start_new_session=True)
    node = rclpy.create_node('flooder', context=ros_context)
    try:
        from rclpy.executors import SingleThreadedExecutor
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(node)
        publisher = node.create_publisher(RackCommand, 'rack_command', 10)
        assert spin_until(executor, lambda: publisher.get_subscription_count() > 0, 20.0)
        msg = RackCommand(name=list(RACKS), position=[0.2] * 6)
        for round_ in range(3):
            t_end = time.monotonic() + 0.7
            while time.monotonic() < t_end:
                publisher.publish(msg)
            if round_ == 2:
                os.killpg(sim.pid, signal.SIGINT)
                t_end = time.monotonic() + 0.3
                while time.monotonic() < t_end:
                    publisher.publish(msg)
        out, err = sim.communicate(timeout=20)
        assert sim.returncode == 0, err
        assert 'Traceback' not in err and 'RuntimeError' not in err, err
    finally:
        if sim.poll() is None:
            os.killpg(sim.pid, signal.SIGKILL)
            sim.wait(timeout=10)
        node.destroy_node()


@pytest.mark.ros
def test_cli_refuses_at_once_and_reads_files_strictly(ros_context, tmp_path):
    s = Stack(ros_context)
    try:
        assert s.controller_mode('DRIVES_OFF')
        proc, out, elapsed = run_cli('move', '--length', '0.25', '--a', '0', '0', '--b', '0',
                                     '0', '--timeout', '30')
        assert proc.returncode == 1 and out['error_code'] == -4 and 'enable' in out['message']
        assert elapsed < 25.0          # refused, not timed out (30 s)
        for text, reason in (('', 'must be a mapping'), ('- 1\n', 'must be a mapping'),
                             ('waypoints: [{time: .inf, length: 0.2, a: [0, 0], b: [0, 0]}]',
                              'finite'),
                             ('waypoints: [{time: 1, length: 0.2, a: [0, 0, 5], b: [0, 0]}]',
                              'list of 2 finite numbers')):
            path = tmp_path / 'trajectory.yaml'
            path.write_text(text)
            proc, out, _ = run_cli('follow', str(path))
            assert proc.returncode == 1 and 'Traceback' not in proc.stderr, proc.stderr
            assert out['error_code'] == -1 and reason in out['message'], out
        path.write_text('waypoints: [{time: 9000.0, length: 0.2, a: [0, 0], b: [0, 0]}]')
        proc, out, _ = run_cli('follow', str(path))
        assert proc.returncode == 1 and out['error_code'] == -1, out
        assert 'max_duration' in out['message']
        for argv, reason in ((['move', '--length', '0.2', '--a', '0', '0', '--b', '0', '0',
                               '--timeout', 'nan'], '--timeout'),
                             (['move', '--length', '0.2', '--a', '0', '0', '--b', '0', '0',
                               '--tolerance-counts', '-1'], '--tolerance-counts'),
                             (['state', '--timeout', '1e300'], '--timeout')):
            proc, _, _ = run_cli(*argv)
            assert proc.returncode == 2 and reason in proc.stderr, proc.stderr
        assert s.children.alive()
    finally:
        s.close()


def _children(pid):
    with open('/proc/%d/task/%d/children' % (pid, pid)) as stream:
        return [int(c) for c in stream.read().split()]


def _cmdline(pid):
    with open('/proc/%d/cmdline' % pid, 'rb') as stream:
        return stream.read().decode(errors='replace')


@pytest.mark.ros
def test_bringup_keeps_the_stack_when_one_node_dies():
    import shutil
    bringup = subprocess.Popen([shutil.which('dsbeam'), 'bringup', '--sim'],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                               start_new_session=True)
    children = {}
    try:
        deadline = time.monotonic() + 20
        while len(_children(bringup.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(2.0)                  # past fork and exec: the children's own command lines
        children.update({pid: _cmdline(pid) for pid in _children(bringup.pid)})
        sim = next(pid for pid, cmd in children.items() if 'lib/dsbeam_sim_node/sim' in cmd)
        controller = next(pid for pid, cmd in children.items() if 'lib/dsbeam_control/con' in cmd)
        os.kill(sim, signal.SIGKILL)
        time.sleep(3.0)
        assert bringup.poll() is None, 'bringup ended with one child'
        assert controller in _children(bringup.pid)
        os.killpg(bringup.pid, signal.SIGINT)
        _, err = bringup.communicate(timeout=60)
        assert bringup.returncode == 0
        assert 'sim_node ended' in err and 'keep running' in err, err
    finally:
        if bringup.poll() is None:
            os.killpg(bringup.pid, signal.SIGKILL)
            bringup.wait(timeout=10)
        for pid in children:             # the nodes bringup started, by their own ids
            try:
                os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
