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
        s.spin_for(4.0)
        assert second.proc.poll() is None
        moved = np.max(np.abs(s.racks() - held))
        assert moved < 5e-4, moved                      # it moved 10 mm before the guard
        assert min(lengths) > 0.21 - 5e-4, min(lengths)
    finally:
        s.close()
