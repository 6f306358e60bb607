"""rosbag2 bags in split MCAP files: layout, readers, a killed writer and its repair, bad input."""

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from dsbeam_control.recording.bag import BagError, SplitBagWriter, closed_parts, open_parts
from dsbeam_control.recording.info import bag_info
from dsbeam_control.recording.repair import repair
from dsbeam_control.recording.types import UnknownTypeError, definition
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

CHUNK = 1 << 20     # rosbags closes an MCAP chunk past 1 MiB of uncompressed records
STORE = get_typestore(Stores.ROS2_JAZZY)


def joint_state(i):
    """The CDR bytes of a six-rack JointState numbered ``i``."""
    cls = STORE.types['sensor_msgs/msg/JointState']
    header = STORE.types['std_msgs/msg/Header'](
        stamp=STORE.types['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id='dsbeam_base')
    msg = cls(header=header, name=['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1',
                                   'rack_c2'],
              position=np.full(6, 0.2) + i * 1e-6, velocity=np.zeros(6), effort=np.zeros(6))
    return bytes(STORE.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def read_all(path):
    """Every (topic, time, data) of the bag in time order, read by rosbags."""
    with Reader(path) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def metadata(path):
    with open(os.path.join(path, 'metadata.yaml'), encoding='utf-8') as f:
        return YAML(typ='safe').load(f)['rosbag2_bagfile_information']


def test_a_split_bag_is_what_rosbag2_writes_and_every_reader_opens_it(tmp_path):
    bag = tmp_path / 'run'
    writer = SplitBagWriter(bag, split_seconds=1.0)
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    writer.add_topic('/rack_command', 'dsbeam_msgs/msg/RackCommand')
    t0 = 1_700_000_000 * 10**9
    for i in range(3500):                    # 3.5 s of stamps at 1 kHz: four files
        writer.write('/joint_states', t0 + i * 10**6, joint_state(i))
    writer.close()
    assert [p.name for _, p in closed_parts(bag)] == ['run_%d.mcap' % k for k in range(4)]
    assert not open_parts(bag)
    meta = metadata(bag)
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['run_%d.mcap' % k for k in range(4)]
    assert meta['message_count'] == 3500 and sum(f['message_count'] for f in meta['files']) == 3500
    assert meta['duration']['nanoseconds'] == 3499 * 10**6
    (topic,) = [t for t in meta['topics_with_message_count'] if t['message_count']]
    assert topic['topic_metadata']['type_description_hash'] == definition(
        'sensor_msgs/msg/JointState')[1]
    messages = read_all(bag)
    assert [m[2] for m in messages] == [joint_state(i) for i in range(3500)]   # in order
    for _, file in closed_parts(bag):        # each file alone: indexed, zstd chunks
        with open(file, 'rb') as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
            assert summary.statistics.message_count == sum(
                1 for _ in reader.iter_messages(log_time_order=True))
    info = bag_info(bag)
    assert info['topics']['/joint_states']['count'] == 3500
    assert info['topics']['/joint_states']['rate'] == pytest.approx(1000, rel=1e-3)


def test_type_hashes_are_rosidl_s(tmp_path):
    from ament_index_python.packages import get_package_share_directory
    share = get_package_share_directory('dsbeam_msgs')
    for name in ('RackCommand', 'ArmState', 'DriveStatus', 'DriveEmergency'):
        with open(os.path.join(share, 'msg', name + '.json'), encoding='utf-8') as f:
            hashes = {h['type_name']: h['hash_string'] for h in json.load(f)['type_hashes']}
        msgtype = 'dsbeam_msgs/msg/' + name
        assert definition(msgtype)[1] == hashes[msgtype]


KILLED_WRITER = textwrap.dedent('''
    import os, sys
    sys.path.insert(0, {here!r})
    from test_bag import joint_state
    from dsbeam_control.recording.bag import SplitBagWriter
    writer = SplitBagWriter(sys.argv[1], split_seconds=1.0)
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    t0 = 1_700_000_000 * 10**9
    for i in range(int(sys.argv[2])):
        writer.write('/joint_states', t0 + i * 10**5, joint_state(i))   # 10 kHz of stamps
    print('written', flush=True)
    os.kill(os.getpid(), 9)
''')


def test_a_killed_recording_is_repaired_losing_at_most_one_chunk(tmp_path):
    script = tmp_path / 'writer.py'
    script.write_text(KILLED_WRITER.format(here=os.path.dirname(os.path.abspath(__file__))))
    bag, written = tmp_path / 'killed', 15000
    proc = subprocess.run([sys.executable, str(script), str(bag), str(written)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL and 'written' in proc.stdout, proc.stderr
    assert [p.name for _, p in closed_parts(bag)] == ['killed_0.mcap']     # 10000 in 1 s
    assert [i for i, _ in open_parts(bag)] == [1]
    info = bag_info(bag)                     # the closed file reads before the repair
    assert info['message_count'] == 10000 and info['unfinished']
    report = repair(bag)
    (recovered,) = report['recovered_files']
    assert recovered['file'] == 'killed_1.mcap' and recovered['truncated']
    assert recovered['messages'] > 0                # its complete chunks came back
    lost = written - report['message_count']
    assert 0 < lost <= CHUNK // len(joint_state(0)) + 1, lost   # the open chunk, no more
    messages = read_all(bag)
    assert [m[2] for m in messages] == [joint_state(i) for i in range(written - lost)]
    for _, file in closed_parts(bag):
        with open(file, 'rb') as f:
            assert sum(1 for _ in make_reader(f).iter_messages(log_time_order=True)) > 0
    assert not open_parts(bag) and bag_info(bag)['message_count'] == written - lost
    again = repair(bag)                      # nothing left to repair: a no-op
    assert again['recovered_files'] == [] and again['message_count'] == written - lost


def test_a_broken_file_is_recovered_as_far_as_it_reads(tmp_path):
    bag = tmp_path / 'b'
    writer = SplitBagWriter(bag, split_seconds=1.0)
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    for i in range(100):
        writer.write('/joint_states', 10**18 + i * 10**6, joint_state(i))
    writer.close()
    (bag / 'b_1.mcap').write_bytes(b'\x89MCAP0\r\n' + os.urandom(5000))  # garbage after magic
    (bag / 'b_2.mcap').write_bytes(b'')
    report = repair(bag)
    assert sorted(f['file'] for f in report['recovered_files']) == ['b_1.mcap', 'b_2.mcap']
    assert all(f['messages'] == 0 for f in report['recovered_files'])
    assert report['files'] == ['b_0.mcap'] and report['message_count'] == 100
    assert [p.name for _, p in closed_parts(bag)] == ['b_0.mcap']     # empty files removed
    assert len(read_all(bag)) == 100


def test_bad_input_is_refused_with_the_reason(tmp_path):
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagError, match='not an empty folder'):
        SplitBagWriter(tmp_path / 'full')
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError, match='not an empty folder'):
        SplitBagWriter(tmp_path / 'file')
    for split in (0.5, float('nan'), float('inf'), -1.0):
        with pytest.raises(BagError, match='split_seconds'):
            SplitBagWriter(tmp_path / 'new', split_seconds=split)
    writer = SplitBagWriter(tmp_path / 'ok')
    with pytest.raises(UnknownTypeError, match='foo_msgs/msg/Bar'):
        writer.add_topic('/x', 'foo_msgs/msg/Bar')
    writer.close()
    assert metadata(tmp_path / 'ok')['message_count'] == 0   # an empty bag is still a bag
    with pytest.raises(BagError, match='no metadata.yaml'):
        bag_info(tmp_path / 'full')
    with pytest.raises(BagError, match='not a bag folder'):
        repair(tmp_path / 'file')


LIMITED_WRITER = textwrap.dedent('''
    import os, resource, sys
    sys.path.insert(0, {here!r})
    from test_bag import joint_state
    from dsbeam_control.recording.bag import SplitBagWriter
    limit = int(sys.argv[3])
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    writer = SplitBagWriter(sys.argv[1], split_seconds=1.0)
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    writer.add_topic('/noise', 'std_msgs/msg/String')
    for i in range(int(sys.argv[2])):
        if not writer.write('/joint_states', 10**18 + i * 10**6, joint_state(i)):
            break
    # The next file gets messages that do not compress, until the limit stops it.
    for i in range(100000):
        if not writer.write('/noise', 10**18 + 2 * 10**9 + i, os.urandom(3000)):
            break
    written = writer.message_count
    writer.close()                       # after the failure: nothing more, no exception
    writer.write('/joint_states', 10**18 + 3 * 10**9, joint_state(0))
    print(written, writer.not_written, writer.failure, sep='\\n', flush=True)
''')


@pytest.mark.parametrize('limit', [200_000, 3_000_000])
def test_a_file_size_limit_stops_the_bag_keeping_every_closed_file(tmp_path, limit):
    # 200 kB: the failing file has no complete chunk and goes; 3 MB: it keeps two chunks,
    # left for repair, which recovers them.
    script = tmp_path / 'writer.py'
    script.write_text(LIMITED_WRITER.format(here=os.path.dirname(os.path.abspath(__file__))))
    bag = tmp_path / 'limited'
    proc = subprocess.run([sys.executable, str(script), str(bag), '1000', str(limit)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    written, not_written, failure = proc.stdout.strip().splitlines()
    assert 'File too large' in failure and int(not_written) == 2, proc.stdout
    assert [p.name for _, p in closed_parts(bag)] == ['limited_0.mcap']
    assert len(read_all(bag)) == 1000                 # the closed file, whole
    info = bag_info(bag)
    assert info['complete'] is False and 'File too large' in info['stopped'], info
    if limit < CHUNK:
        assert not open_parts(bag) and sorted(os.listdir(bag)) == ['limited_0.mcap',
                                                                   'metadata.yaml']
        assert 'repair' not in failure
        return
    assert [i for i, _ in open_parts(bag)] == [1] and 'dsbeam bag repair' in failure
    report = repair(bag)
    assert report['recovered_files'][0]['messages'] > 0
    assert 1000 < report['message_count'] < int(written)
    assert report['message_count'] == len(read_all(bag))
