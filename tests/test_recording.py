"""dsbeam record over real DDS: nothing lost, the offered QoS and type hashes kept, a kill repaired.

A publisher in the test counts what it sends on the stack's topic names in a namespace of its
own; ``dsbeam record --namespace`` records them as a child process.
"""

import os
import shutil
import signal
import time

import pytest
from ros_helpers import spin_until

NAMESPACE = '/record_test'


def _publish_counted(node, executor, publishers, count, rate=1000.0):
    """Publish ``count`` messages on each publisher at ``rate``; return how many were sent."""
    from sensor_msgs.msg import JointState

    from dsbeam_msgs.msg import RackCommand
    racks = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']
    joint = JointState(name=racks, position=[0.2] * 6)
    command = RackCommand(name=racks, position=[0.2] * 6)
    start = time.monotonic()
    for i in range(count):
        joint.header.stamp = command.header.stamp = node.get_clock().now().to_msg()
        joint.position[0] = command.position[0] = 0.2 + i * 1e-6
        publishers['joint_states'].publish(joint)
        publishers['rack_command'].publish(command)
        lag = start + (i + 1) / rate - time.monotonic()
        if lag > 0:
            executor.spin_once(timeout_sec=lag)     # paced at the rate, spinning meanwhile
    return count


def _source(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from dsbeam_msgs.msg import RackCommand
    node = rclpy.create_node('bag_source', namespace=NAMESPACE, context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    # A reliable KEEP_LAST writer drops what its history overwrites before the recorder
    # acknowledged it: 1 s of history covers a recorder starved by a loaded machine.
    publishers = {'joint_states': node.create_publisher(JointState, 'joint_states', 1000),
                  'rack_command': node.create_publisher(RackCommand, 'rack_command', 1000)}
    latched = node.create_publisher(String, 'description', QoSProfile(
        depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    latched.publish(String(data='published once, before the recorder started'))
    return node, executor, publishers


def _recorder(child_process, bag, *extra):
    return child_process([shutil.which('dsbeam'), 'record', str(bag), '--namespace', NAMESPACE,
                          '--split-seconds', '1', *extra])


def _wait_subscribed(node, executor, topics, timeout=60.0):
    # Matched by the writers themselves (the graph shows a subscription before it matched).
    writers = [p for p in node.publishers if p.topic_name.rsplit('/', 1)[-1] in topics]
    return spin_until(executor, lambda: all(p.get_subscription_count() >= 1 for p in writers),
                      timeout)


@pytest.mark.ros
def test_record_keeps_every_message_the_qos_and_the_type_hashes(ros_context, tmp_path,
                                                                   child_process):
    from dsbeam_control.recording.info import bag_info
    from rosbags.rosbag2 import Reader
    node, executor, publishers = _source(ros_context)
    bag = tmp_path / 'run'
    recorder = _recorder(child_process, bag)
    try:
        assert _wait_subscribed(node, executor, ['joint_states', 'rack_command', 'description'])
        sent = _publish_counted(node, executor, publishers, 3000)
        executor.spin_once(timeout_sec=1.0)           # the last ones on their way
        os.killpg(recorder.proc.pid, signal.SIGINT)
        recorder.proc.wait(timeout=30)
        assert recorder.proc.returncode == 0, recorder.stop()
        info = bag_info(bag)
        topics = info['topics']
        for name in ('joint_states', 'rack_command'):
            assert topics[NAMESPACE + '/' + name]['count'] == sent, (name, topics)
        assert topics[NAMESPACE + '/description']['count'] == 1       # latched: got it late
        assert info['complete'] is True and info['losses'] == {}, info
        # The official ROS 2 decoder (mcap-ros2-support) reads every message of every file.
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
        decoded = 0
        for name in info['files']:
            with open(bag / name, 'rb') as f:
                reader = make_reader(f, decoder_factories=[DecoderFactory()])
                decoded += sum(1 for _ in reader.iter_decoded_messages())
        assert decoded == info['message_count'], (decoded, info['message_count'])
        assert len(info['files']) >= 3                                 # 1 s files over 3 s
        assert not {'/rosout', '/parameter_events'} & set(topics)
        for name in ('joint_states', 'rack_command', 'description'):
            offered = node.get_publishers_info_by_topic(NAMESPACE + '/' + name)[0]
            assert topics[NAMESPACE + '/' + name]['type_hash'] == str(offered.topic_type_hash)
        with Reader(bag) as reader:
            qos = {c.topic: c.ext.offered_qos_profiles[0] for c in reader.connections}
        assert qos[NAMESPACE + '/description'].durability.name == 'TRANSIENT_LOCAL'
        assert qos[NAMESPACE + '/joint_states'].reliability.name == 'RELIABLE'
        # (History and depth are not told over DDS: the graph, and so the bag, has depth 0.)
        from ros_helpers import run_cli
        png = tmp_path / 'run.png'
        proc, out, _ = run_cli('bag', 'plot', str(bag), '--namespace', NAMESPACE, '--out',
                               str(png))
        assert proc.returncode == 0 and out['joint_states'] == out['rack_command'] == sent, out
        assert out['max_tracking_error'] < 1e-5     # the streams carry the same positions
        assert png.stat().st_size > 10000
        proc, out, _ = run_cli('bag', 'plot', str(bag))              # nothing at the root
        assert proc.returncode == 1 and 'no /joint_states' in out['message'], out
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_a_killed_recorder_is_repaired_and_every_reader_opens_the_bag(ros_context, tmp_path,
                                                                     child_process):
    from dsbeam_control.recording.bag import open_parts
    from mcap.reader import make_reader
    from ros_helpers import run_cli
    from rosbags.rosbag2 import Reader
    node, executor, publishers = _source(ros_context)
    bag = tmp_path / 'killed'
    recorder = _recorder(child_process, bag, '--topics', 'joint_states', 'rack_command')
    try:
        assert _wait_subscribed(node, executor, ['joint_states', 'rack_command'])
        sent = _publish_counted(node, executor, publishers, 2500)
        executor.spin_once(timeout_sec=1.0)
        os.killpg(recorder.proc.pid, signal.SIGKILL)
        recorder.proc.wait(timeout=30)
        assert open_parts(bag), 'the open file of the killed recorder is missing'
        proc, out, _ = run_cli('bag', 'repair', str(bag))
        assert proc.returncode == 0 and out['success'], proc.stdout + proc.stderr
        assert out['recovered_files'] and not open_parts(bag)
        proc, info, _ = run_cli('bag', 'info', str(bag))
        assert proc.returncode == 0 and 'unfinished' not in info
        # The killed file's open chunk is gone: the bag says it is not complete, and why.
        assert info['complete'] is False and 'cut off' in info['repaired'], info
        counts = [info['topics'][NAMESPACE + '/' + t]['count']
                  for t in ('joint_states', 'rack_command')]
        # Lost: what sat in the open MCAP chunk (1 MiB, about 1.5 s of both streams here).
        assert all(sent - 2000 <= c <= sent for c in counts), (sent, counts)
        assert NAMESPACE + '/description' not in info['topics']      # --topics: only these
        with Reader(bag) as reader:                                  # rosbags, in time order
            stamps = [t for _, t, _ in reader.messages()]
        assert stamps == sorted(stamps) and len(stamps) == sum(counts)
        for name in info['files']:                                   # mcap, indexed
            with open(bag / name, 'rb') as f:
                assert make_reader(f).get_summary().statistics.message_count > 0
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_record_refuses_bad_arguments_with_the_reason(tmp_path):
    from ros_helpers import run_cli
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    for argv, reason in ((['record', str(tmp_path / 'full'), '--duration', '1'],
                          'not an empty folder'),
                         (['record', str(tmp_path / 'a'), '--split-seconds', '0.1'],
                          '--split-seconds'),
                         (['record', str(tmp_path / 'b'), '--duration', 'nan'], '--duration'),
                         (['record', str(tmp_path / 'c'), '--namespace', '9x'], 'namespace')):
        proc, _, _ = run_cli(*argv, timeout=60)
        assert proc.returncode in (1, 2) and reason in proc.stderr, (argv, proc.stderr)
        assert 'Traceback' not in proc.stderr
    proc, out, _ = run_cli('bag', 'info', str(tmp_path / 'full'))
    assert proc.returncode == 1 and 'no metadata.yaml' in out['message']


@pytest.mark.ros
def test_a_recorder_stopped_for_3_s_counts_what_its_bag_lacks(ros_context, tmp_path,
                                                              child_process):
    # The stack's streams keep a short history (STREAM_DEPTH): a recorder that is not
    # scheduled for longer misses what it overwrote. The bag must say so, exactly.
    from dsbeam_control.node_tools import STREAM_DEPTH
    from dsbeam_control.recording.info import bag_info
    from sensor_msgs.msg import JointState
    node, executor, _ = _source(ros_context)
    stream = node.create_publisher(JointState, 'joint_states_short', STREAM_DEPTH)
    bag = tmp_path / 'stopped'
    recorder = _recorder(child_process, bag, '--topics', 'joint_states_short')
    # 1.6 kB messages: 3 s of them at 250 Hz (1.2 MB) are more than the publisher's history
    # and the transport's buffers hold, so the stop costs messages whatever the buffer sizes.
    message = JointState(name=['x'] * 200, position=[0.0] * 200)

    def publish(count):
        for _ in range(count):
            message.header.stamp = node.get_clock().now().to_msg()
            stream.publish(message)
            executor.spin_once(timeout_sec=0.004)
        return count
    try:
        assert spin_until(executor, lambda: stream.get_subscription_count() >= 1, 60.0)
        sent = publish(250)
        before_stop = time.time_ns()              # every later message is sent in the stop
        executor.spin_once(timeout_sec=0.5)
        os.killpg(recorder.proc.pid, signal.SIGSTOP)
        try:
            sent += publish(750)
        finally:
            os.killpg(recorder.proc.pid, signal.SIGCONT)
        resumed_at = time.time_ns()
        sent += publish(250)
        executor.spin_once(timeout_sec=1.0)
        os.killpg(recorder.proc.pid, signal.SIGINT)
        recorder.proc.wait(timeout=30)
        assert recorder.proc.returncode == 0, recorder.stop()
        info = bag_info(bag)
        topic = NAMESPACE + '/joint_states_short'
        recorded = info['topics'][topic]['count']
        lost = info['losses'].get(topic, {'lost': 0})['lost']
        # Every message is in the bag or counted as lost: nothing is unaccounted for, and the
        # bag claims to be complete exactly when nothing was lost. (Here the stop costs
        # messages; a machine whose transport buffers held all 1.2 MB would lose none.)
        assert recorded + lost == sent, (recorded, info['losses'], sent)
        assert info['complete'] is (lost == 0), info
        if lost == 0:
            return
        loss = info['losses'][topic]
        # The middleware's count and the sequence numbers agree.
        assert loss['sequence_gaps'] == loss['lost'] == sum(h['missing'] for h in loss['holes'])
        widest = max(loss['holes'], key=lambda h: h['missing'])
        # The hole lies in the stop: between the times the messages around it were sent.
        assert before_stop - 0.1e9 <= widest['after_ns'] < widest['before_ns'], widest
        assert widest['before_ns'] <= resumed_at + 0.5e9, (widest, resumed_at)
    finally:
        node.destroy_node()


@pytest.mark.ros
def test_a_file_size_limit_stops_the_recording_in_one_line_and_keeps_what_closed(
        ros_context, tmp_path, child_process):
    # A disk that fills up, played by the file size limit of the recorder's process: small
    # files close first, then one grows past the limit.
    import sys

    import numpy as np
    from dsbeam_control.recording.bag import closed_parts, open_parts
    from dsbeam_control.recording.info import bag_info
    from mcap.reader import make_reader
    from sensor_msgs.msg import JointState
    node, executor, publishers = _source(ros_context)
    limit = 200_000
    bag = tmp_path / 'full'
    argv = [sys.executable, '-c', 'import os, resource, sys; resource.setrlimit('
            'resource.RLIMIT_FSIZE, (%d, %d)); os.execv(sys.argv[1], sys.argv[1:])'
            % (limit, limit), shutil.which('dsbeam'), 'record', str(bag), '--namespace',
            NAMESPACE, '--topics', 'joint_states', '--split-seconds', '1']
    recorder = child_process(argv)
    try:
        assert _wait_subscribed(node, executor, ['joint_states'])
        _publish_counted(node, executor, publishers, 600, rate=200.0)     # 3 small files
        rng = np.random.default_rng(22)
        big = JointState(name=['x'] * 200)
        deadline = time.monotonic() + 30.0
        while recorder.proc.poll() is None and time.monotonic() < deadline:
            big.position = rng.random(200).tolist()       # 1.6 kB that do not compress
            publishers['joint_states'].publish(big)
            executor.spin_once(timeout_sec=0.002)
        assert recorder.proc.poll() is not None, 'the recorder went on past the limit'
        out = recorder.stop()
        assert recorder.proc.returncode == 1, out
        assert 'Traceback' not in out, out
        stopped = [line for line in out.splitlines() if line.startswith('recorder: stopped')]
        assert len(stopped) == 1 and 'File too large' in stopped[0], out
        assert not open_parts(bag), 'an unfinished part was left behind'
        assert not [p for p in bag.iterdir() if p.is_dir()], list(bag.iterdir())
        closed = closed_parts(bag)
        assert len(closed) >= 2, closed
        for _, file in closed:                           # every closed file reads whole
            with open(file, 'rb') as f:
                assert make_reader(f).get_summary().statistics.message_count > 0
        info = bag_info(bag)
        assert info['complete'] is False and 'File too large' in info['stopped'], info
        assert info['files'] == [f.name for _, f in closed]
    finally:
        node.destroy_node()

