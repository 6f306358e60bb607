"""sim_node over real DDS, in its own process: the driver interface, watchdog, refusals, scenes."""

import os
import sys

import numpy as np
import pytest
from ros_helpers import HERE, RACKS, DriveClient, spin_until

REPO = os.path.dirname(HERE)
SIM = os.path.join(REPO, 'ros2_ws', 'install', 'dsbeam_sim_node', 'lib', 'dsbeam_sim_node',
                   'sim_node')
SCENES = os.path.join(REPO, 'dsbeam_sim_node', 'scenes')


@pytest.fixture
def sim(request, ros_context, child_process):
    # The watchdog test runs the drives' watchdog at 0.3 s; the others at the test stacks'
    # loaded-machine value (tests/test_controller.py): a stall of this test's process on a
    # loaded machine must not turn them into tests of the watchdog.
    watchdog = getattr(request, 'param', '3.0')
    proc = child_process([SIM, '--ros-args', '-p', 'watchdog_timeout:=' + watchdog])
    client = DriveClient(ros_context)
    assert spin_until(client.executor, lambda: client.joints and client.status, 20.0), \
        'sim_node did not come up: ' + proc.stop()
    yield client, proc
    assert proc.proc.poll() is None, 'sim_node died: ' + proc.stop()
    client.executor.shutdown()
    client.node.destroy_node()


@pytest.mark.ros
@pytest.mark.parametrize('sim', ['0.3'], indirect=True)
def test_driver_interface_enable_move_stop_watchdog(sim):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, _ = sim
    g = ArmGeometry.default()
    assert client.joints[-1].name == RACKS
    assert client.status[-1].state == 0                       # DISABLED at start
    start = client.racks()
    np.testing.assert_allclose(start, rack_lengths_exact(g, [0.2, 0, 0, 0, 0]),
                               atol=g.encoder_step)
    target = rack_lengths_exact(g, [0.205, 0.0, 2.0, 0.0, 0.0])
    client.stream(target, 0.3)                               # disabled: ignored
    np.testing.assert_allclose(client.racks(), start, atol=1e-12)
    assert client.command('enable').success
    client.stream(target, 1.5)
    np.testing.assert_allclose(client.racks(), target, atol=2 * g.encoder_step)
    assert client.status[-1].state == 1                       # ENABLED while streaming
    # Watchdog: the stream stops; the drives hold and say so.
    client.spin_for(0.8)
    assert client.status[-1].state == 2 and client.status[-1].watchdog_tripped
    assert 'watchdog' in client.status[-1].message
    held = client.racks()
    client.spin_for(0.3)
    np.testing.assert_allclose(client.racks(), held, atol=1e-12)
    # Stop while streaming: hold, and a new command resumes.
    client.stream(rack_lengths_exact(g, [0.2, 0, 0, 0, 0]), 0.3)
    response = client.command('stop')
    assert response.success and response.error_code == 0
    client.spin_for(0.1)
    assert client.status[-1].state == 2
    assert client.command('recover').success                  # no fault: nothing to clear
    assert client.command('disable').success
    client.spin_for(0.2)
    assert client.status[-1].state == 0


@pytest.mark.ros
def test_bad_commands_are_refused_and_the_state_is_kept(sim):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, proc = sim
    g = ArmGeometry.default()
    assert client.command('enable').success
    good = rack_lengths_exact(g, [0.21, 0, 0, 0, 0])
    client.stream(good, 1.0)
    before = client.racks()
    bad = [
        (np.full(6, 0.6), RACKS),                                  # beyond the longest L
        (rack_lengths_exact(g, [0.2, 0, 0, 0, 0])[:5], RACKS[:5]),  # five racks
        (np.array([np.nan] * 6), RACKS),                           # NaN
        (good, ['rack_a'] + RACKS[1:]),                            # unknown name
        (np.array([0.2, 0.3, 0.1, 0.2, 0.2, 0.2]), RACKS),         # past the bend limit
    ]
    for positions, names in bad:
        for _ in range(20):
            client.send(positions, names=names)
            client.spin_for(0.01)
    np.testing.assert_allclose(client.racks(), before, atol=2 * g.encoder_step)
    assert proc.proc.poll() is None
    # Velocity beyond the limit.
    client.send(good, velocity=[1.0] * 6)
    client.spin_for(0.2)
    np.testing.assert_allclose(client.racks(), before, atol=2 * g.encoder_step)


@pytest.mark.ros
def test_ground_truth_visuals_and_inconsistent_racks(sim):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, proc = sim
    g = ArmGeometry.default()
    assert spin_until(client.executor, lambda: client.paths and client.markers, 10.0)
    assert client.paths[-1].header.frame_id == 'dsbeam_base' and len(client.paths[-1].poses) > 10
    namespaces = {m.ns for m in client.markers[-1].markers}
    assert {'backbone', 'disks', 'racks'} <= namespaces
    assert client.command('enable').success
    # Extremes accepted: fully extended straight, then strongest bend at mid length.
    for x in ([g.length_max, 0, 0, 0, 0], [0.2, 0, 0.99 * g.max_curvature, 0, 0]):
        target = rack_lengths_exact(g, x)
        client.stream(target, 4.0 if x[0] == g.length_max else 6.0)
        np.testing.assert_allclose(client.racks(), target, atol=2 * g.encoder_step)
    # An inconsistent rack set (the sixth condition broken by 50 um) is applied by least
    # squares and reported as strain, never a crash.
    target = rack_lengths_exact(g, [0.2, 0, 5.0, 0, 0]) + np.array([0, 0, 0, 5e-5, 5e-5, 5e-5])
    client.stream(target, 6.0)
    state = client.fresh_state()
    assert state.valid and abs(state.consistency_residual) > 2e-5
    assert max(abs(v) for v in state.rack_strain) > 1e-5
    assert state.tier == 'kinematic' and 'free space' in state.tier_reason
    assert proc.proc.poll() is None


@pytest.mark.ros
def test_scenes_load_and_a_malformed_one_is_refused(sim):
    client, _ = sim
    assert spin_until(client.executor, lambda: client.state, 10.0)
    assert client.state[-1].tier == 'kinematic'
    request = client.LoadScene.Request(scene_file=os.path.join(SCENES, 'mid_span_push.yaml'))
    response = client.call(client.load_scene, request)
    assert response.success and response.tier == 'statics_rigid', response.message
    state = client.fresh_state()
    assert state.tier == 'statics_rigid' and state.valid
    bad = client.LoadScene.Request(scene_yaml='name: broken\nloads:\n  - {s: 0.1, force: [1]}\n')
    response = client.call(client.load_scene, bad)
    assert not response.success and response.error_code == -11
    assert 'line 3' in response.message and 'stays' in response.message
    assert response.tier == 'statics_rigid'                      # the running scene stays
    both = client.LoadScene.Request(scene_yaml='name: a', scene_file='b.yaml')
    assert not client.call(client.load_scene, both).success
    # The box (the obstacle type added through the registry) end to end: scene file, physics,
    # and its marker, turned by the scene's rotation (45 degrees about y).
    request = client.LoadScene.Request(scene_file=os.path.join(SCENES, 'box_wall.yaml'))
    response = client.call(client.load_scene, request)
    assert response.success and response.tier == 'statics_rigid', response.message

    def box_marker():
        from visualization_msgs.msg import Marker
        return next((m for m in (client.markers[-1].markers if client.markers else ())
                     if m.ns == 'obstacles' and m.type == Marker.CUBE), None)
    assert spin_until(client.executor, lambda: box_marker() is not None, 10.0)
    box = box_marker()
    assert (box.scale.x, box.scale.y, box.scale.z) == pytest.approx((0.02, 0.1, 0.02))
    assert box.pose.orientation.y == pytest.approx(np.sin(np.pi / 8), abs=1e-6)
    assert client.fresh_state().valid



@pytest.mark.ros
def test_a_state_rate_above_the_servo_rate_gives_one_state_per_servo_step(ros_context,
                                                                          child_process):
    # The arm state runs after a servo step: at most one per step, whatever state_rate asks.
    proc = child_process([SIM, '--ros-args', '-p', 'rate:=100.0', '-p', 'state_rate:=500.0'])
    client = DriveClient(ros_context)
    try:
        assert spin_until(client.executor, lambda: client.joints and client.state, 20.0), \
            'sim_node did not come up: ' + proc.stop()
        client.spin_for(0.5)
        joints, states = len(client.joints), len(client.state)
        client.spin_for(2.0)
        new_joints, new_states = len(client.joints) - joints, len(client.state) - states
        assert new_joints > 50 and 0 < new_states <= new_joints + 2, (new_joints, new_states)
        assert proc.proc.poll() is None, 'sim_node died: ' + proc.stop()
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


DISK_SCENE = """name: twisting disks
loads: [{s: 0.1, force: [0.0, 0.5, 0.0]}]
racks: elastic
disks: {joint_torsion_stiffness: 0.5, bay_buckling: true, disk_count: 15}
"""


@pytest.mark.ros
def test_a_disks_scene_resolves_the_disks_and_says_why(sim):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    client, _ = sim
    g = ArmGeometry.default()
    free = client.fresh_state()
    response = client.call(client.load_scene, client.LoadScene.Request(scene_yaml=DISK_SCENE))
    assert response.success and response.tier == 'disks', response.message
    assert 'joint twist, bay buckling need disks' in response.tier_reason, response.tier_reason
    state = client.fresh_state()
    assert state.tier == 'disks' and state.valid
    # The push compresses a rack, far below the Euler load of its bays between two disks.
    assert state.bay_buckling_factor > 1.0
    # The push at s = 0.1 m towards +y moves the tip towards +y a little (the racks stretch).
    assert state.tip_pose.position.y > free.tip_pose.position.y + 1e-5
    assert max(abs(e) for e in state.rack_strain) > 0
    # Moving under the disks physics: the state follows the racks (each evaluation a 3D solve
    # off the servo loop), and the servos reach their target.
    assert client.command('enable').success
    target = rack_lengths_exact(g, [0.21, 0.0, 1.0, 0.0, 0.0])
    first = len(client.joints)
    client.stream(target, 1.5)
    np.testing.assert_allclose(client.racks(), target, atol=2 * g.encoder_step)
    # Each evaluation (a tenth of a second or more) runs on the model worker: the servo loop
    # kept its rate meanwhile. Stamps are the servo steps' own times; on the loop's thread
    # the evaluations, due every 20 ms, would have stopped it again and again: 8 gaps over
    # 50 ms, 40 % of the stream's time, when tried. A machine stall makes one long gap, or a
    # few short ones: it fails one of the two ways asked here at most, the evaluations both.
    stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
                       for m in client.joints[first:]])
    assert len(stamps) > 100
    gaps = np.diff(stamps)
    long = gaps[gaps > 0.05]
    assert long.size <= 2 or long.sum() < (stamps[-1] - stamps[0]) / 6, np.sort(gaps)[-5:]
    client.spin_for(0.5)
    state = client.fresh_state()
    assert state.tier == 'disks' and state.valid
    np.testing.assert_allclose(state.rack_position, client.racks(), atol=2 * g.encoder_step)


if __name__ == '__main__':
    sys.exit(pytest.main([__file__]))
