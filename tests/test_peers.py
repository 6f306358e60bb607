"""Files that are not files, clocks that do not tick (issue 22): the arm still must not move.

Across processes, over real DDS:

- a FIFO given as a scene file to ``sim_node/load_scene`` is refused at once, while the servo
  loop streams ``joint_states`` without a gap; a FIFO given to ``dsbeam follow`` is refused
  before any goal, within its timeout;
- ``use_sim_time:=true`` is refused at start-up by every node of the stack with the reason (the
  stack runs on the steady clock), and refused at run time, the node running on.
"""

import os
import subprocess
import time

import numpy as np
import pytest
from ros_helpers import HERE, DriveClient, run_cli, spin_until

REPO = os.path.dirname(HERE)
INSTALL = os.path.join(REPO, 'ros2_ws', 'install')
SIM = os.path.join(INSTALL, 'dsbeam_sim_node', 'lib', 'dsbeam_sim_node', 'sim_node')
LIB = os.path.join(INSTALL, 'dsbeam_control', 'lib', 'dsbeam_control')


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / 'scene.yaml'
    os.mkfifo(path)
    return str(path)


@pytest.mark.ros
def test_a_fifo_scene_is_refused_at_once_and_the_servo_loop_never_stops(ros_context,
                                                                        child_process, fifo):
    proc = child_process([SIM, '--ros-args', '-p', 'watchdog_timeout:=3.0'])
    client = DriveClient(ros_context)
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0), proc.stop()
        stamps = []
        client.node.create_subscription(
            client.joints[-1].__class__, 'joint_states',
            lambda msg: stamps.append(time.monotonic()), 50)
        request = client.LoadScene.Request(scene_file=fifo)
        started = time.monotonic()
        response = client.call(client.load_scene, request, timeout=10.0)
        answered = time.monotonic() - started
        assert not response.success and 'not a regular file' in response.message, (
            response.message)
        assert answered < 2.0, answered                  # no wait for a writer
        client.spin_for(1.0)
        gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        assert len(stamps) > 100 and max(gaps) < 0.5, max(gaps)
        # A real file still loads, and the running scene is the new one.
        scene = os.path.join(REPO, 'dsbeam_sim_node', 'scenes', 'mid_span_push.yaml')
        response = client.call(client.load_scene, client.LoadScene.Request(scene_file=scene))
        assert response.success, response.message
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


def test_dsbeam_follow_refuses_a_fifo_within_its_timeout(fifo):
    # No stack is needed: the file is refused before any goal is sent.
    started = time.monotonic()
    proc, out, _ = run_cli('follow', fifo, '--timeout', '5')
    assert time.monotonic() - started < 5.0
    assert proc.returncode != 0 and 'not a regular file' in out['message'], out


@pytest.mark.ros
@pytest.mark.parametrize('executable', [
    SIM, os.path.join(LIB, 'controller'), os.path.join(LIB, 'can_driver'),
    os.path.join(LIB, 'recorder'), os.path.join(LIB, 'viewer')])
def test_use_sim_time_is_refused_at_start_up_with_the_reason(executable, tmp_path):
    extra = ['-p', 'emulate:=true'] if executable.endswith('can_driver') else []
    if executable.endswith('recorder'):
        extra = ['-p', 'bag_path:=%s' % (tmp_path / 'bag')]
    if executable.endswith('viewer'):
        extra = ['-p', 'port:=0']
    done = subprocess.run([executable, '--ros-args', '-p', 'use_sim_time:=true'] + extra,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode != 0
    text = done.stdout + done.stderr
    assert 'use_sim_time' in text and 'steady clock' in text, text
    assert 'Traceback' not in text, text


@pytest.mark.ros
def test_use_sim_time_is_refused_at_run_time_and_the_node_runs_on(ros_context, child_process):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    proc = child_process([SIM, '--ros-args', '-p', 'watchdog_timeout:=3.0'])
    client = DriveClient(ros_context)
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0), proc.stop()
        setter = client.node.create_client(SetParameters, 'sim_node/set_parameters')
        request = SetParameters.Request(parameters=[Parameter(
            name='use_sim_time', value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                      bool_value=True))])
        response = client.call(setter, request)
        result = response.results[0]
        assert not result.successful and 'steady clock' in result.reason, result.reason
        client.joints.clear()
        client.spin_for(0.5)
        assert len(client.joints) > 50                   # joint_states go on
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


@pytest.mark.ros
def test_a_second_disabled_simulator_in_the_namespace_does_not_move_the_arm(ros_context,
                                                                           child_process):
    # Issue 22, safety 1: the arm holds at L = 0.21 m; a second, disabled sim_node in the same
    # namespace publishes joint_states (its racks at L = 0.20 m) and drive_status. Whatever the
    # controller then commands, the enabled arm never follows a step its rack limits do not
    # allow: it does not move towards the second simulator's racks.
    from test_controller import Stack
    s = Stack(ros_context)
    try:
        s.enable()
        response = s.move(config=[0.21, 0.0, 0.0, 0.0, 0.0])
        assert response.success, response.message
        assert spin_until(s.executor, lambda: s.truth and abs(
            s.truth[-1].configuration.length - 0.21) < 2e-4, 15.0)
        s.spin_for(1.0)
        held = s.racks()
        second = child_process([SIM, '--ros-args', '-r', '__node:=sim_second', '-p',
                                'initial_length:=0.2'])
        lengths = []
        s.node.create_subscription(s.truth[-1].__class__, 'sim_node/arm_state',
                                   lambda m: lengths.append(m.configuration.length), 100)
        diagnostics = _diagnostics(s)
        second_up = []
        s.node.create_subscription(s.truth[-1].__class__, 'sim_second/arm_state',
                                   second_up.append, 10)
        # Wait for the second simulator to run (a loaded machine starts it slowly), then for
        # the controller to see two sources; both publish meanwhile and after.
        assert spin_until(s.executor, lambda: second_up, 30.0), second.stop()
        assert spin_until(s.executor, lambda: any(
            _mode(d) == 'SOURCE_CONFLICT' for d in diagnostics), 10.0), [
                _mode(d) for d in diagnostics[-3:]]
        s.spin_for(2.0)
        assert second.proc.poll() is None
        moved = np.max(np.abs(s.racks() - held))
        assert moved < 5e-4, moved                      # it moved 10 mm before the guard
        assert min(lengths) > 0.21 - 5e-4, min(lengths)
        # The controller knows: it holds, says so naming both publishers, and refuses goals.
        conflict = [d for d in diagnostics if _mode(d) == 'SOURCE_CONFLICT']
        assert conflict, [_mode(d) for d in diagnostics[-3:]]
        text = conflict[-1].status[0].message
        assert '/sim_node' in text and '/sim_second' in text, text
        response = s.move(config=[0.22, 0.0, 0.0, 0.0, 0.0])
        assert not response.success and 'two sources publish on' in response.message, (
            response.message)
        # The second one gone: the controller trusts the one left and takes goals again.
        _in_command_again_once_gone(s, second, 0.215)
    finally:
        s.close()


def _in_command_again_once_gone(stack, other, length):
    other.stop()
    assert stack.controller_mode('HOLDING', 15.0)
    response = stack.move(config=[length, 0.0, 0.0, 0.0, 0.0])
    assert response.success, response.message


def _diagnostics(stack):
    from diagnostic_msgs.msg import DiagnosticArray
    seen = []
    stack.node.create_subscription(DiagnosticArray, 'diagnostics', seen.append, 50)
    return seen


def _mode(diagnostic):
    values = {kv.key: kv.value for kv in diagnostic.status[0].values}
    return values.get('mode')


@pytest.mark.ros
def test_two_controllers_in_one_namespace_neither_moves_the_arm(ros_context, child_process):
    # Issue 22, safety 1: a second controller in the namespace streams rack_command beside the
    # first. The drives follow neither while both are live, and each controller refuses goals
    # naming the other; once it is gone, the first takes goals again.
    from test_controller import LOADED_MACHINE, Stack

    from dsbeam_msgs.msg import DriveStatus
    from dsbeam_msgs.srv import MoveTo
    s = Stack(ros_context)
    try:
        s.enable()
        held = s.racks()
        other = child_process([os.path.join(LIB, 'controller'), '--ros-args', '-r',
                               '__node:=controller_b', '--params-file', os.path.join(
                                   INSTALL, 'dsbeam_control', 'share', 'dsbeam_control',
                                   'config', 'controller.yaml')]
                              + [a for p in LOADED_MACHINE for a in ('-p', p)])
        status = []
        s.node.create_subscription(DriveStatus, 'drive_status', status.append, 50)
        assert spin_until(s.executor, lambda: status and 'two command sources' in status[-1]
                          .message, 30.0), other.stop()
        # Each controller knows of the other once its own reader of rack_command has matched
        # the other's writer, which can come after the drives' reader did (full runs asked one
        # in between, the first once and the second once, and it took the goal): wait until
        # both report the conflict.
        for controller in ('controller', 'controller_b'):
            assert s.controller_mode('SOURCE_CONFLICT', 30.0, controller), (controller,
                                                                           other.stop())
        for name in ('controller/move_to', 'controller_b/move_to'):
            request = MoveTo.Request()
            request.goal.type = 0
            request.goal.configuration.length = 0.24
            request.goal.configuration.a = [0.0, 0.0]
            request.goal.configuration.b = [0.0, 0.0]
            response = s.call(MoveTo, name, request)
            assert not response.success and 'another node publishes on' in response.message, (
                name, response.message)
        s.spin_for(1.0)
        assert np.max(np.abs(s.racks() - held)) < 5e-4
        _in_command_again_once_gone(s, other, 0.21)
    finally:
        s.close()


# ------------------------------------------------------------------- the command line (22)
def _dsbeam():
    import shutil
    return shutil.which('dsbeam')


def test_kin_with_standard_input_closed_answers_in_one_line():
    done = subprocess.run(['bash', '-c', '"$0" kin racks <&-', _dsbeam()], capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2 and 'standard input is closed' in done.stderr, done.stderr
    assert 'Traceback' not in done.stderr


def test_a_reader_that_goes_away_ends_the_command_quietly():
    import json
    proc = subprocess.Popen([_dsbeam(), 'kin', 'racks'], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()                                  # as `| head -c1` does, at once
    line = json.dumps({'length': 0.2, 'a': [1.0, 0.0], 'b': [0.0, 0.0]}) + '\n'
    try:
        proc.stdin.write(line * 20000)
        proc.stdin.close()
    except BrokenPipeError:
        pass                                             # it ended first: that is the point
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and 'Traceback' not in err, err


def _interrupt_after(argv, seconds, until=None):
    """Run dsbeam ARGV, SIGINT it after ``seconds`` (or once ``until()`` holds, 60 s at most)."""
    import json
    import signal
    proc = subprocess.Popen([_dsbeam(), *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    if until is None:
        time.sleep(seconds)
    else:
        end = time.monotonic() + 60.0
        while not until() and time.monotonic() < end and proc.poll() is None:
            pass
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert 'Traceback' not in err, err
    return proc.returncode, json.loads(out.strip().splitlines()[-1]) if out.strip() else None


@pytest.mark.ros
def test_ctrl_c_on_a_waiting_command_answers_in_one_json_line():
    code, out = _interrupt_after(['state', '--timeout', '30'], 3.0)
    assert code == 130 and out['error_code'] == -8 and 'interrupted' in out['message'], out


@pytest.mark.ros
def test_ctrl_c_on_move_stops_the_motion_it_started(ros_context):
    from test_controller import Stack
    s = Stack(ros_context)
    try:
        s.enable()
        start = s.racks()

        def moving():
            s.spin_for(0.05)
            return s.truth and np.max(np.abs(np.array(s.truth[-1].rack_position) - start)) > 2e-3
        code, out = _interrupt_after(['move', '--length', '0.28', '--a', '0', '0', '--b', '0',
                                      '0', '--speed', '0.3', '--timeout', '60'], 0.0, moving)
        assert code == 130 and 'the motion was stopped' in out['message'], out
        assert s.controller_mode('HOLDING', 10.0)
        s.spin_for(1.0)
        held = s.racks()
        s.spin_for(1.0)
        assert np.max(np.abs(s.racks() - held)) < 2e-5      # holding, not going on
        assert np.max(np.abs(held - start)) > 1e-3          # it had moved, and stopped short
        assert held[0] < 0.27
    finally:
        s.close()


@pytest.mark.ros
def test_a_parameter_request_with_an_invalid_type_id_is_answered_with_the_reason(
        ros_context, child_process):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters, SetParametersAtomically
    proc = child_process([SIM, '--ros-args', '-p', 'watchdog_timeout:=3.0'])
    client = DriveClient(ros_context)

    def parameter(type_id, value=2.5):
        return Parameter(name='watchdog_timeout',
                         value=ParameterValue(type=type_id, double_value=value))
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0), proc.stop()
        setter = client.node.create_client(SetParameters, 'sim_node/set_parameters')
        atomic = client.node.create_client(SetParametersAtomically,
                                           'sim_node/set_parameters_atomically')
        getter = client.node.create_client(GetParameters, 'sim_node/get_parameters')
        # One result per parameter: the good one set, the bad type id and NOT_SET refused.
        response = client.call(setter, SetParameters.Request(parameters=[
            parameter(ParameterType.PARAMETER_DOUBLE), parameter(42),
            parameter(ParameterType.PARAMETER_NOT_SET)]))
        good, bad, unset = response.results
        assert good.successful, good.reason
        assert not bad.successful and 'type id 42' in bad.reason and '3 (double)' in bad.reason
        assert not unset.successful and unset.reason
        # All or nothing: a bad type id refuses the whole atomic request.
        response = client.call(atomic, SetParametersAtomically.Request(parameters=[
            parameter(ParameterType.PARAMETER_DOUBLE, 4.0), parameter(200)]))
        assert not response.result.successful and 'type id 200' in response.result.reason
        values = client.call(getter, GetParameters.Request(names=['watchdog_timeout'])).values
        assert values[0].double_value == 2.5
        client.joints.clear()
        client.spin_for(0.5)
        assert len(client.joints) > 50 and proc.proc.poll() is None     # running on
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


@pytest.mark.ros
def test_a_burst_of_200_move_to_requests_at_once_is_answered_in_full(ros_context,
                                                                    child_process):
    # On a machine loaded by two busy loops, as the issue saw it: with rclpy's default service
    # history of 10, requests the executor had not taken yet were overwritten unanswered.
    import sys

    from dsbeam_control.node_tools import SERVICE_DEPTH
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from test_controller import Stack

    from dsbeam_msgs.msg import ErrorCode
    from dsbeam_msgs.srv import MoveTo
    for _ in range(2):
        child_process([sys.executable, '-c', 'while True: pass'])
    s = Stack(ros_context)
    try:
        s.enable()
        # The client keeps every answer too: its own history must hold the whole burst.
        client = s.node.create_client(MoveTo, 'controller/move_to', qos_profile=QoSProfile(
            depth=SERVICE_DEPTH, reliability=ReliabilityPolicy.RELIABLE))
        assert client.wait_for_service(timeout_sec=10.0)
        futures, lengths = [], [0.2 + 0.0002 * (i % 50) for i in range(200)]
        for length in lengths:
            request = MoveTo.Request()
            request.goal.type = 0
            request.goal.configuration.length = length
            request.goal.configuration.a = [0.0, 0.0]
            request.goal.configuration.b = [0.0, 0.0]
            request.goal.speed_scaling = 1.0
            futures.append(client.call_async(request))   # all at once: the worst burst
        assert spin_until(s.executor, lambda: all(f.done() for f in futures), 60.0), (
            '%d of 200 requests got no answer' % sum(not f.done() for f in futures))
        answers = [f.result() for f in futures]
        refused = {ErrorCode.BUSY, ErrorCode.PREEMPTED}
        for answer in answers:
            assert answer.success or (answer.error_code in refused and answer.message), answer
        accepted = [length for length, a in zip(lengths, answers, strict=True) if a.success]
        s.spin_for(3.0)
        if accepted:      # the arm went where the newest accepted goal said, nowhere else
            final = s.truth[-1].configuration.length
            assert abs(final - accepted[-1]) < 1e-3, (final, accepted[-1])
    finally:
        s.close()
