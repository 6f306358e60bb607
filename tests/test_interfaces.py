"""Every dsbeam_msgs interface builds, imports, is documented and round-trips over real DDS."""

import os
import re
import sys

import pytest
from ros_helpers import HERE, spin_until

MSGS_DIR = os.path.join(os.path.dirname(HERE), 'dsbeam_msgs')
RACK_NAMES = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']


def _interface_files():
    for sub in ('msg', 'srv', 'action'):
        for name in sorted(os.listdir(os.path.join(MSGS_DIR, sub))):
            yield sub, name


def test_every_interface_file_is_generated_and_imports():
    import peer_modules
    cmake = open(os.path.join(MSGS_DIR, 'CMakeLists.txt')).read()
    for sub, name in _interface_files():
        assert '"%s/%s"' % (sub, name) in cmake, '%s/%s is not in CMakeLists.txt' % (sub, name)
        stem = os.path.splitext(name)[0]
        assert hasattr(peer_modules.module(sub), stem), 'dsbeam_msgs.%s.%s missing' % (sub, stem)


@pytest.mark.parametrize('sub,name', list(_interface_files()))
def test_every_field_is_documented(sub, name):
    # A field line is "<type> <name>[ = value]"; each must carry a comment (unit, frame, meaning).
    undocumented = []
    for line in open(os.path.join(MSGS_DIR, sub, name)):
        code = line.split('#', 1)[0].strip()
        if code and code != '---' and '#' not in line:
            undocumented.append(code)
    assert not undocumented, 'fields without a comment in %s/%s: %s' % (sub, name, undocumented)


def test_error_codes_are_distinct_and_success_is_zero():
    from dsbeam_msgs.msg import ErrorCode
    codes = {k: getattr(ErrorCode, k) for k in dir(ErrorCode)
             if re.fullmatch(r'[A-Z_]+', k) and k != 'SLOT_TYPES'}
    assert len(codes) >= 10
    assert codes['SUCCESS'] == 0
    assert len(set(codes.values())) == len(codes)
    assert all(v < 0 for k, v in codes.items() if k != 'SUCCESS')


def test_rack_names_are_the_documented_order():
    text = open(os.path.join(MSGS_DIR, 'msg', 'RackCommand.msg')).read()
    assert ', '.join(RACK_NAMES) in text


def _message_round_trip(executor, node, name, cls, timeout):
    from interface_peer import QOS, REQUEST_SEED
    from ros_fill import fill

    sent = fill(cls(), REQUEST_SEED)
    received = []
    pub = node.create_publisher(cls, 'dsbeam_test/in/' + name, QOS)
    sub = node.create_subscription(cls, 'dsbeam_test/out/' + name, received.append, QOS)
    try:
        # Publish until the echo arrives: discovery takes a moment, and the first messages may
        # go out before the peer's subscription matched.
        if not spin_until(executor, lambda: received, timeout, 0.05, lambda: pub.publish(sent)):
            return 'message %s: no echo' % name
        return None if received[0] == sent else 'message %s: changed in transit' % name
    finally:
        node.destroy_publisher(pub)
        node.destroy_subscription(sub)


def _service_round_trip(executor, node, name, cls, timeout):
    from interface_peer import REQUEST_SEED, RESPONSE_SEED
    from ros_fill import fill

    client = node.create_client(cls, 'dsbeam_test/srv/' + name)
    try:
        if not spin_until(executor, client.service_is_ready, timeout):
            return 'service %s: not available' % name
        future = client.call_async(fill(cls.Request(), REQUEST_SEED))
        if not spin_until(executor, future.done, timeout):
            return 'service %s: no response' % name
        expected = fill(cls.Response(), RESPONSE_SEED)
        expected.success = True  # the peer's verdict on the request it received
        if future.result() != expected:
            return 'service %s: wrong response %r' % (name, future.result())
        return None
    finally:
        node.destroy_client(client)


def _action_round_trip(executor, node, name, cls, timeout):
    from interface_peer import FEEDBACK_SEED, REQUEST_SEED, RESULT_SEED
    from rclpy.action import ActionClient
    from ros_fill import fill

    client = ActionClient(node, cls, 'dsbeam_test/action/' + name)
    feedback = []
    try:
        if not spin_until(executor, client.server_is_ready, timeout):
            return 'action %s: server not available' % name
        goal_future = client.send_goal_async(
            fill(cls.Goal(), REQUEST_SEED), feedback_callback=lambda m: feedback.append(m.feedback))
        if not spin_until(executor, goal_future.done, timeout) or not goal_future.result().accepted:
            return 'action %s: goal not accepted' % name
        result_future = goal_future.result().get_result_async()
        if not spin_until(executor, result_future.done, timeout):
            return 'action %s: no result' % name
        expected = fill(cls.Result(), RESULT_SEED)
        expected.error_code = 0  # the peer's verdict on the goal it received
        if result_future.result().result != expected:
            return 'action %s: wrong result %r' % (name, result_future.result().result)
        spin_until(executor, lambda: feedback, 2.0)
        if not feedback or feedback[0] != fill(cls.Feedback(), FEEDBACK_SEED):
            return 'action %s: feedback missing or changed' % name
        return None
    finally:
        client.destroy()


def _round_trip_all(executor, node, timeout):
    """Publish, call and send a goal for every interface against an echo peer; return failures."""
    from interface_peer import ACTIONS, MESSAGES, SERVICES

    checks = ([(_message_round_trip, item) for item in MESSAGES]
              + [(_service_round_trip, item) for item in SERVICES]
              + [(_action_round_trip, item) for item in ACTIONS])
    failures = [check(executor, node, name, cls, timeout) for check, (name, cls) in checks]
    return [f for f in failures if f]


@pytest.mark.ros
def test_round_trip_between_two_nodes_in_one_process(ros_context):
    import rclpy
    from interface_peer import InterfacePeer
    from rclpy.executors import SingleThreadedExecutor

    peer_node = rclpy.create_node('dsbeam_peer', context=ros_context)
    test_node = rclpy.create_node('dsbeam_tester', context=ros_context)
    InterfacePeer(peer_node)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(peer_node)
    executor.add_node(test_node)
    try:
        assert rclpy.get_rmw_implementation_identifier() == 'rmw_fastrtps_cpp'
        assert _round_trip_all(executor, test_node, timeout=10.0) == []
    finally:
        executor.shutdown()
        test_node.destroy_node()
        peer_node.destroy_node()


@pytest.mark.ros
def test_round_trip_across_two_processes(ros_context, child_process):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    peer = child_process([sys.executable, os.path.join(HERE, 'interface_peer.py')])
    node = rclpy.create_node('dsbeam_tester_remote', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        failures = _round_trip_all(executor, node, timeout=20.0)
        assert peer.proc.poll() is None, 'peer exited: ' + peer.stop()
        assert failures == []
    finally:
        executor.shutdown()
        node.destroy_node()
