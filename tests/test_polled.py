"""Polled subscriptions: taken by the node's loop, never by the executor (real DDS, one node)."""

import time

import pytest
from dsbeam_control.polled import PolledSubscription
from dsbeam_control.spinning import AwakeDeadline
from dsbeam_control.stream_codec import decode
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros


@pytest.fixture
def node(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node('polled_tester', context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    yield node, executor
    executor.shutdown()
    node.destroy_node()


def _wait_for(polled, count, seen, timeout=10.0):
    deadline = AwakeDeadline(timeout)
    while len(seen) < count and not deadline.expired():
        polled.take(lambda msg, info: seen.append((msg, info)))
        time.sleep(0.01)
    return seen


def _matched(publisher, timeout=10.0):
    deadline = AwakeDeadline(timeout)
    while publisher.get_subscription_count() < 1 and not deadline.expired():
        time.sleep(0.01)


def test_messages_are_taken_in_order_by_take_and_never_by_the_executor(node):
    node, executor = node
    polled = PolledSubscription(node, JointState, 'polled_states', 10)
    pub = node.create_publisher(JointState, 'polled_states', 10)
    _matched(pub)
    for k in range(5):
        pub.publish(JointState(position=[float(k)]))
    # The executor waits its whole timeout: the pending messages do not wake it (no
    # busy spin) and it runs no callback for them.
    start = time.thread_time()
    for _ in range(5):
        executor.spin_once(timeout_sec=0.1)
    assert time.thread_time() - start < 0.2, 'the executor spun on the polled messages'
    seen = _wait_for(polled, 5, [])
    assert [m.position.tolist() for m, _ in seen] == [[float(k)] for k in range(5)]
    sequences = [info['publication_sequence_number'] for _, info in seen]
    assert sequences == sorted(sequences) and len(set(sequences)) == 5
    assert polled.take(lambda *_: pytest.fail('nothing is left to take')) == 0


def test_a_flood_costs_at_most_the_history_and_keeps_the_newest(node):
    node, _ = node
    polled = PolledSubscription(node, JointState, 'polled_flood', 4, raw=True)
    pub = node.create_publisher(JointState, 'polled_flood', 100)
    _matched(pub)
    for k in range(40):
        pub.publish(JointState(position=[float(k)]))
    seen = []
    deadline = AwakeDeadline(10.0)
    while not (seen and seen[-1] == [39.0]) and not deadline.expired():
        taken = polled.take(lambda raw, info: seen.append(decode(raw).first.tolist()))
        assert taken <= 4
        time.sleep(0.01)
    assert seen[-1] == [39.0]


@pytest.mark.parametrize('depth', [0, -1, 2.5, None, True])
def test_a_history_depth_below_one_is_refused(node, depth):
    with pytest.raises(ValueError, match='depth >= 1'):
        PolledSubscription(node[0], JointState, 'polled_bad', depth)


def test_a_best_effort_reader_takes_a_reliable_writers_stream_in_order(node):
    from rclpy.qos import ReliabilityPolicy
    node, _ = node
    polled = PolledSubscription(node, JointState, 'polled_best_effort', 10, raw=True,
                                reliable=False)
    assert polled.subscription.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    assert PolledSubscription(node, JointState, 'polled_reliable', 10).subscription \
        .qos_profile.reliability == ReliabilityPolicy.RELIABLE
    pub = node.create_publisher(JointState, 'polled_best_effort', 10)     # reliable
    _matched(pub)
    for k in range(5):
        pub.publish(JointState(position=[float(k)]))
    seen = _wait_for(polled, 5, [])
    assert [decode(raw).first.tolist() for raw, _ in seen] == [[float(k)] for k in range(5)]


@pytest.mark.parametrize('reliable', [None, 0, 'yes'])
def test_a_reliability_other_than_true_or_false_is_refused(node, reliable):
    with pytest.raises(ValueError, match='reliable must be True or False'):
        PolledSubscription(node[0], JointState, 'polled_bad', 10, reliable=reliable)
