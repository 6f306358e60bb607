"""Namespaces: every name of the stack is relative, so two arms share one ROS domain.

Each arm is a simulator and a controller started in a namespace of its own (``-r __ns:=``, as
``dsbeam bringup --namespace`` does); its test node lives in the same namespace and uses the
same relative names as the CLI.
"""

import os

import numpy as np
import pytest
from ros_helpers import run_cli, spin_until
from test_controller import Stack

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STEP = 2 * np.pi * 0.005 / 4096     # one encoder count of the default arm [m]
ARM_TOPICS = ('joint_states', 'rack_command', 'drive_status', 'diagnostics',
              'controller/arm_state', 'sim_node/arm_state', 'sim_node/markers')


def _spin_both(arms, seconds):
    """Spin every arm's executor in turn for ``seconds`` (each test node has its own)."""
    return spin_until(arms[0].executor, lambda: False, seconds,
                      on_wait=lambda: [a.executor.spin_once(timeout_sec=0.0) for a in arms[1:]])


@pytest.mark.ros
def test_two_namespaced_arms_in_one_domain_move_apart(ros_context):
    left = Stack(ros_context, namespace='/left')
    right = Stack(ros_context, namespace='/right')
    try:
        left.enable()
        right.enable()
        # Each arm's whole interface sits under its namespace; nothing of it at the root.
        # Discovery reports each endpoint on its own (the controller's publishers can be known
        # before its subscriptions), so the graph is read once every endpoint has been seen.
        wanted = {ns + '/' + t for ns in ('/left', '/right') for t in ARM_TOPICS}

        def discovered():
            return (wanted <= {name for name, _ in left.node.get_topic_names_and_types()}
                    and all(arm.node.count_publishers('rack_command') >= 1
                            and arm.node.count_subscribers('joint_states') >= 1
                            for arm in (left, right)))
        spin_until(left.executor, discovered, 15.0)
        topics = {name for name, _ in left.node.get_topic_names_and_types()}
        assert not wanted - topics, 'not advertised: %s' % sorted(wanted - topics)
        assert not {'/' + t for t in ARM_TOPICS} & topics, sorted(topics)
        for arm in (left, right):        # one command source per arm: no crosstalk
            assert arm.node.count_publishers('rack_command') == 1
            assert arm.node.count_subscribers('joint_states') == 1   # its own controller

        # Different goals at the same time: each arm ends at its own.
        goals = {'left': ([0.04, 0.0, 0.22], [0.45, 0.0, 1.0]),
                 'right': ([-0.02, 0.03, 0.2], [-0.2, 0.3, 1.0])}
        answers = {name: arm.move(tip=goals[name][0], direction=goals[name][1])
                   for name, arm in (('left', left), ('right', right))}
        for name, answer in answers.items():
            assert answer.success and answer.error_code == 0, (name, answer.message)
        _spin_both([left, right], max(a.planned_duration for a in answers.values()) + 0.5)
        for name, arm in (('left', left), ('right', right)):
            assert np.linalg.norm(arm.tip() - goals[name][0]) < 1e-6, name

        # Disabling one arm's drives leaves the other enabled and moving.
        assert left.command('drive/disable').success
        assert left.controller_mode('DRIVES_OFF')
        assert right.controller_mode('HOLDING'), 'the right arm saw the left drives disabled'
        answer = right.move(config=[0.22, 0.1, 0.0, 0.0, 0.0])
        assert answer.success, answer.message
        _spin_both([right, left], answer.planned_duration + 0.5)

        # The CLI reaches the arm its --namespace names, and only that arm.
        held_left = left.racks()
        proc, out, _ = run_cli('move', '--namespace', 'left', '--length', '0.2', '--a', '0', '0',
                               '--b', '0', '0', '--timeout', '30')
        assert proc.returncode == 1 and out['error_code'] == -4, out     # left is disabled
        proc, out, _ = run_cli('state', '--namespace', '/right', '--timeout', '30')
        assert proc.returncode == 0, proc.stderr
        assert out['length'] == pytest.approx(0.22, abs=1e-3), out
        proc, out, _ = run_cli('state', '--timeout', '2')          # no arm at the root
        assert proc.returncode == 1 and 'controller/arm_state' in out['message'], out
        np.testing.assert_allclose(left.racks(), held_left, atol=2 * STEP)
        assert left.children.alive() and right.children.alive(), 'a node died'
    finally:
        left.close()
        right.close()


@pytest.mark.parametrize('command', [['state'], ['move', '--length', '0.2'], ['bringup', '--sim']])
@pytest.mark.parametrize('namespace, rule', [
    ('1left', 'starts with a number'), ('left/', "end with a '/'"),
    ('le ft', 'alphanumerics'), ('a//b', "repeated '/'")])
def test_a_bad_namespace_is_refused_with_the_rule(command, namespace, rule):
    proc, out, _ = run_cli(*command, '--namespace', namespace, timeout=30)
    assert proc.returncode == 2 and out is None, proc.stdout
    assert namespace in proc.stderr and rule in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr


@pytest.mark.parametrize('package, node, value', [
    ('dsbeam_control', 'controller', ('max_waypoints', 1000)),
    ('dsbeam_control', 'can_driver', ('interface', 'virtual')),
    ('dsbeam_sim_node', 'sim_node', ('rate', 250.0))])
@pytest.mark.parametrize('namespace', ['/', '/left', '/lab/arm_2'])
def test_the_shipped_parameter_files_apply_in_any_namespace(package, node, value, namespace):
    """The node key of a parameter file matches the fully qualified node name (rcl)."""
    import rclpy
    from rclpy.context import Context
    path = os.path.join(REPO, package, 'config', node + '.yaml')
    context = Context()
    rclpy.init(context=context, args=['--ros-args', '--params-file', path])
    try:
        n = rclpy.create_node(node, namespace=namespace, context=context,
                              automatically_declare_parameters_from_overrides=True,
                              start_parameter_services=False, enable_rosout=False)
        name, expected = value
        assert n.has_parameter(name), '%s: no %s from %s' % (n.get_fully_qualified_name(),
                                                               name, path)
        assert n.get_parameter(name).value == expected
        n.destroy_node()
    finally:
        context.try_shutdown()


@pytest.mark.parametrize('command', [['state'], ['bringup', '--sim']])
def test_a_namespace_too_long_for_the_names_the_stack_forms_is_refused(command):
    # 240 characters pass as a namespace, but the names the nodes form under it do not (a full
    # name has at most 247): refused before any node starts, with the room there is.
    proc, out, _ = run_cli(*command, '--namespace', 'a' * 240, timeout=30)
    assert proc.returncode == 2 and out is None, proc.stdout
    assert 'too long' in proc.stderr and 'at most 198 characters' in proc.stderr, proc.stderr
    assert 'Traceback' not in proc.stderr
    # One that leaves room for every name is taken (here: nothing runs there, state times out).
    proc, out, _ = run_cli('state', '--namespace', 'a' * 190, '--timeout', '1', timeout=30)
    assert proc.returncode == 1 and 'arm_state' in out['message'], out
