"""can_driver over real DDS with emulated CiA 402 drives on python-can's virtual bus.

The node runs in its own process (``emulate:=true``: the drives live in that process, the only
place a virtual bus reaches); the test talks to it through the same interface as to sim_node.
"""

import os
import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import HERE, RACKS, DriveClient, spin_until, wait_for_controller_mode
from test_controller import LOADED_MACHINE

REPO = os.path.dirname(HERE)
DRIVER = os.path.join(REPO, 'ros2_ws', 'install', 'dsbeam_control', 'lib', 'dsbeam_control',
                      'can_driver')
CONFIG = os.path.join(REPO, 'dsbeam_control', 'config', 'can_driver.yaml')


@pytest.fixture
def driver(ros_context, child_process):
    # Supervision timeouts above what a loaded 2-core machine delays the emulated drives (in
    # this process, sharing its GIL) by: 0.39 s heartbeat and 0.12 s feedback gaps were seen.
    proc = child_process([DRIVER, '--ros-args', '--params-file', CONFIG, '-p', 'emulate:=true',
                          '-p', 'watchdog_timeout:=0.3', '-p', 'heartbeat_timeout:=0.6',
                          '-p', 'feedback_timeout:=0.5'])
    client = DriveClient(ros_context)
    assert spin_until(client.executor, lambda: client.joints and client.status, 20.0), \
        'can_driver did not come up: ' + proc.stop()
    yield client, proc
    assert proc.proc.poll() is None, 'can_driver died: ' + proc.stop()
    client.executor.shutdown()
    client.node.destroy_node()


def _inject(client, fault, rack='', code=0):
    request = client.InjectFault.Request(fault=fault, rack=rack, error_code=code)
    return client.call(client.inject, request)


def _status(client, predicate, timeout=3.0):
    return spin_until(client.executor, lambda: client.status and predicate(client.status[-1]),
                      timeout)


@pytest.mark.ros
def test_enable_stream_and_feedback_like_the_simulator(driver):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, _ = driver
    g = ArmGeometry.default()
    assert client.joints[-1].name == RACKS
    start = rack_lengths_exact(g, [0.2, 0, 0, 0, 0])
    np.testing.assert_allclose(client.racks(), start, atol=g.encoder_step)
    assert client.status[-1].state == 0                          # disabled
    assert client.command('enable').success
    assert _status(client, lambda s: s.state == 2 and list(s.rack_state) == [2] * 6)
    goal = rack_lengths_exact(g, [0.22, 2.0, 1.0, 2.0, 0.0])
    for k in range(1, 101):                                      # 1 s ramp at 100 Hz
        client.send(start + (goal - start) * k / 100)
        client.spin_for(0.01)
    client.joints.clear()
    client.stream(goal, 0.5)
    np.testing.assert_allclose(client.racks(), goal, atol=g.encoder_step)
    assert len(client.joints) > 0.5 * 250 * 0.25                 # /joint_states streaming
    # The command stream read best effort, the feedback written reliably (polled.py).
    graph = client.node.get_subscriptions_info_by_topic('rack_command')
    assert [i.qos_profile.reliability.name for i in graph if i.node_name == 'can_driver'] \
        == ['BEST_EFFORT']
    graph = client.node.get_publishers_info_by_topic('joint_states')
    assert [i.qos_profile.reliability.name for i in graph if i.node_name == 'can_driver'] \
        == ['RELIABLE']
    assert _status(client, lambda s: s.state == 1)               # following the stream
    load = client.status[-1].bus_load
    assert 0.02 < load <= 0.5, load                              # measured, under the ceiling
    # The watchdog: commands stop, the drives hold.
    assert _status(client, lambda s: s.state == 2 and s.watchdog_tripped, 2.0)
    assert client.command('stop').success
    assert client.command('disable').success
    assert _status(client, lambda s: s.state == 0)


@pytest.mark.ros
def test_drive_fault_emcy_heartbeat_loss_and_bus_off_stop_safely_and_recover(driver):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, _ = driver
    g = ArmGeometry.default()
    assert client.command('enable').success
    response = _inject(client, 'drive_fault', 'rack_c1', 0x4210)
    assert response.success, response.message
    assert _status(client, lambda s: s.state == 3)
    status = client.status[-1]
    assert 'drive 5 fault: EMCY 0x4210' in status.message
    assert status.rack_error_code[4] == 0x4210 and status.rack_state[4] == 3
    assert spin_until(client.executor, lambda: client.emcy, 2.0)
    emcy = client.emcy[0]
    assert (emcy.rack, emcy.node_id, emcy.error_code) == ('rack_c1', 5, 0x4210)
    assert 'temperature' in emcy.description
    # In fault: commands do not move the racks, enable is refused until recover.
    held = client.racks()
    client.stream(rack_lengths_exact(g, [0.21, 0, 0, 0, 0]), 0.3)
    np.testing.assert_allclose(client.racks(), held, atol=2 * g.encoder_step)
    response = client.command('enable')
    assert not response.success and response.error_code == -5
    assert client.command('recover').success
    assert _status(client, lambda s: s.state == 0 and s.rack_error_code[4] == 0)
    assert client.command('enable').success
    # A drive whose heartbeat stops is lost.
    assert _inject(client, 'heartbeat_loss', 'rack_p1').success
    assert _status(client, lambda s: s.state == 3 and 'drive 2 lost' in s.message)
    assert not client.command('recover').success                 # still lost
    assert _inject(client, 'restore', 'rack_p1').success
    client.spin_for(0.2)
    assert client.command('recover').success
    assert client.command('enable').success
    # Bus-off: a safe stop; recover reopens the bus and reconfigures the drives.
    assert _inject(client, 'bus_off').success
    assert _status(client, lambda s: s.state == 3 and 'bus-off' in s.message)
    assert client.command('recover').success
    assert client.command('enable').success
    # Malformed and unexpected frames change nothing.
    assert _inject(client, 'malformed').success
    client.spin_for(0.3)
    assert client.status[-1].state == 2
    bad = _inject(client, 'melt', 'rack_p0')
    assert not bad.success and 'must be one of' in bad.message


@pytest.mark.ros
def test_out_of_limit_commands_are_refused_and_homing(driver):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, proc = driver
    g = ArmGeometry.default()
    assert client.command('enable').success
    before = client.racks()
    for positions in (np.full(6, 0.6), np.array([np.nan] * 6),
                      np.array([0.2, 0.3, 0.1, 0.2, 0.2, 0.2])):
        client.repeat(positions, 0.2)
    # Bytes that are no RackCommand (the driver decodes the stream itself): a command cut
    # short, one whose name list claims more entries than it carries, noise. Refused alike.
    from rclpy.serialization import serialize_message

    from dsbeam_msgs.msg import RackCommand
    whole = serialize_message(RackCommand(name=list(RACKS), position=[0.3] * 6))
    damaged = [whole[:-9], whole[:20] + b'\xff\xff\x00\x00' + whole[24:], bytes(range(7))]
    for k in range(60):
        client.command_pub.publish(damaged[k % len(damaged)])
        client.spin_for(0.005)
    client.spin_for(0.2)
    np.testing.assert_allclose(client.racks(), before, atol=g.encoder_step)
    assert proc.proc.poll() is None
    away = rack_lengths_exact(g, [0.21, 1.0, 0, 0, 0])
    client.stream(away, 1.0)
    assert client.command('stop').success
    response = client.command('home')
    assert response.success, response.message
    client.spin_for(0.1)
    np.testing.assert_allclose(client.racks(), rack_lengths_exact(g, [0.2, 0, 0, 0, 0]),
                               atol=g.encoder_step)
    assert proc.proc.poll() is None


@pytest.mark.ros
@pytest.mark.parametrize('params,match', [
    (['rate:=400.0'], 'control rate 400 Hz needs'),
    (['mode:=velocity'], "mode must be one of csp, pp, csv, got 'velocity'"),
    (['rack_sign:=[1, 1, 1, 1, 1, 2]'], 'rack_sign'),
    (['home_length:=0.9'], 'home_length'),
    (['interface:=socketcan', 'channel:=dsbeam_nonexistent'], 'did not come up'),
])
def test_bad_parameters_refuse_to_start_with_a_reason(params, match):
    argv = [DRIVER, '--ros-args', '--params-file', CONFIG, '-p', 'emulate:=false']
    for p in params:
        argv += ['-p', p]
    if 'mode:=velocity' in params or 'rate:=400.0' in params:
        argv += ['-p', 'emulate:=true']
    done = subprocess.run(argv, capture_output=True, text=True, timeout=30)
    assert done.returncode != 0
    assert match in done.stdout + done.stderr


@pytest.mark.ros
def test_controller_and_can_driver_reach_a_goal(ros_context):
    from dsbeam_control.bringup import Stack
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact

    from dsbeam_msgs.srv import MoveTo
    # Supervision timeouts above what a loaded 2-core machine delays a cycle by (the drives'
    # consumer time included): this test is about the controller and the driver together.
    stack = Stack(sim=False, can=True, emulate=True, quiet=True, params=LOADED_MACHINE,
                  driver_params=['heartbeat_timeout:=1.0', 'feedback_timeout:=0.5',
                                 'watchdog_timeout:=1.0', 'master_heartbeat_timeout:=1.0'])
    client = DriveClient(ros_context)
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0)
        assert client.command('enable').success
        assert wait_for_controller_mode(client.node, client.executor, 'HOLDING')
        g = ArmGeometry.default()
        request = MoveTo.Request()
        request.goal.type = 0
        request.goal.configuration.length = 0.23
        request.goal.configuration.a = [1.5, -1.0]
        request.goal.configuration.b = [2.0, 0.5]
        request.goal.speed_scaling = 1.0
        mover = client.node.create_client(MoveTo, 'controller/move_to')
        response = client.call(mover, request, timeout=30.0)
        assert response.success, response.message
        goal = rack_lengths_exact(g, [0.23, 1.5, -1.0, 2.0, 0.5])
        # The service returns at the start; a late cycle slows the motion: wait for the racks.
        spin_until(client.executor, lambda: np.max(np.abs(client.racks() - goal))
                   <= 2 * g.encoder_step, 2 * response.planned_duration + 3.0)
        np.testing.assert_allclose(client.racks(), goal, atol=2 * g.encoder_step)
        assert stack.alive()
    finally:
        client.executor.shutdown()
        client.node.destroy_node()
        stack.stop()


@pytest.mark.ros
@pytest.mark.parametrize('fault, rack, code, undo', [
    ('drive_fault', 'rack_c1', 0x2310, None),
    ('heartbeat_loss', 'rack_p1', 0, 'restore'),
    ('bus_off', '', 0, None),
])
def test_controller_refuses_goals_in_fault_and_resumes_without_a_jump(ros_context, fault, rack,
                                                                      code, undo):
    from dsbeam_control.bringup import Stack
    from dsbeam_control.kinematics import ArmGeometry

    from dsbeam_msgs.srv import MoveTo
    # Supervision timeouts above what a loaded 2-core machine delays the emulated drives'
    # heartbeats by (0.4 s seen): this test is about the controller, not supervision timing.
    stack = Stack(sim=False, can=True, emulate='in_process', quiet=True, params=LOADED_MACHINE,
                  driver_params=['heartbeat_timeout:=%s' % ('0.6' if undo else '1.0'),
                                 'feedback_timeout:=0.5', 'watchdog_timeout:=1.0',
                                 'master_heartbeat_timeout:=1.0'])
    client = DriveClient(ros_context)
    step = ArmGeometry.default().encoder_step
    try:
        assert spin_until(client.executor, lambda: client.joints, 20.0)
        assert client.command('enable').success
        assert wait_for_controller_mode(client.node, client.executor, 'HOLDING')
        mover = client.node.create_client(MoveTo, 'controller/move_to')

        def move(length, a):
            request = MoveTo.Request()
            request.goal.type = 0
            request.goal.configuration.length = float(length)
            request.goal.configuration.a = [float(a), 0.0]
            request.goal.configuration.b = [0.0, 0.0]
            return client.call(mover, request, timeout=30.0)
        assert move(0.3, 2.0).success
        client.spin_for(0.4)                                 # mid-motion: the fault
        assert _inject(client, fault, rack, code).success
        assert wait_for_controller_mode(client.node, client.executor, 'DRIVES_OFF')
        response = move(0.2, 0.0)
        assert not response.success and response.error_code == -5
        assert 'fault' in response.message and 'recover' in response.message
        client.spin_for(0.5)
        stopped = client.racks()
        if undo:
            assert _inject(client, undo, rack).success
            client.spin_for(0.2)
        assert client.command('recover').success
        assert client.command('enable').success
        assert wait_for_controller_mode(client.node, client.executor, 'HOLDING')
        client.spin_for(1.0)
        assert np.max(np.abs(client.racks() - stopped)) <= 2 * step    # no jump to the old path
        assert move(0.25, 0.0).success
        assert stack.alive()
    finally:
        client.executor.shutdown()
        client.node.destroy_node()
        stack.stop()


if __name__ == '__main__':
    sys.exit(pytest.main([__file__]))
