"""Damaged bags: repair keeps what reads, says what it lost, and never ends in a traceback.

Every repaired bag is read back by the official ROS 2 decoder (``mcap-ros2-support``, a
test-only dependency nobody here wrote): every message it holds decodes. Damage is seeded:
renamed and copied folders, files cut at many offsets, flipped bytes in the header, in the
compressed data of a chunk and in the summary.
"""

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from dsbeam_control.recording.bag import SplitBagWriter, closed_parts, open_parts
from dsbeam_control.recording.info import bag_info
from dsbeam_control.recording.repair import repair
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from test_bag import joint_state

START = 10**18
STEP = 8 * 10**4             # 0.08 ms between messages: 10000 of each topic in 0.8 s
COUNT = 10000
DSBEAM = shutil.which('dsbeam')


def _string(i):
    """The CDR bytes of a std_msgs/String (little-endian CDR header, length, text, NUL)."""
    text = ('message %d ' % i).encode() * 3 + b'\0'
    return b'\x00\x01\x00\x00' + len(text).to_bytes(4, 'little') + text


@pytest.fixture
def bag(tmp_path):
    """A bag of one 1 s file (10000 JointStates, 10000 Strings) and a second, small one."""
    path = tmp_path / 'run'
    writer = SplitBagWriter(path, split_seconds=1.0)
    writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
    writer.add_topic('/note', 'std_msgs/msg/String')
    for i in range(COUNT + 10):
        stamp = START + i * STEP if i < COUNT else START + 10**9 + i * STEP   # 10 in file 1
        writer.write('/joint_states', stamp, joint_state(i))
        writer.write('/note', stamp + 1, _string(i))
    writer.close()
    assert [p.name for _, p in closed_parts(path)] == ['run_0.mcap', 'run_1.mcap']
    return path


def decoded(path):
    """Every message of the bag's listed files, decoded by mcap-ros2-support: (topic, time)."""
    info = bag_info(path)
    out = []
    for name in info['files']:
        with open(Path(path) / name, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for _, channel, message, ros_msg in reader.iter_decoded_messages(log_time_order=True):
                assert ros_msg is not None
                out.append((channel.topic, message.log_time))
    assert len(out) == info['message_count']
    return out


def chunks_of(file):
    """[(start offset, end offset, {topic: messages}, (first, last) log time)] of a file."""
    with open(file, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        times = {}
        for _, channel, message in reader.iter_messages():
            times.setdefault(channel.topic, []).append(message.log_time)
    out = []
    for index in summary.chunk_indexes:
        counts = {topic: sum(index.message_start_time <= t <= index.message_end_time
                             for t in stamps) for topic, stamps in times.items()}
        out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length,
                    counts, (index.message_start_time, index.message_end_time)))
    return out


def test_a_renamed_or_copied_bag_repairs_to_every_file_it_had(bag, tmp_path):
    whole = decoded(bag)
    renamed = tmp_path / 'renamed'
    bag.rename(renamed)
    copied = tmp_path / 'elsewhere' / 'copy'
    shutil.copytree(renamed, copied)
    for folder in (renamed, copied):
        report = repair(folder)
        assert report['files'] == ['run_0.mcap', 'run_1.mcap'], report
        assert report['message_count'] == 2 * (COUNT + 10) and not report['missing_files']
        assert report['recovered_files'] == []          # sound files are left as they are
        assert decoded(folder) == whole
        assert bag_info(folder)['complete'] is None     # written by a bare writer: unknown


def test_a_listed_file_that_is_gone_is_reported_not_dropped_silently(bag):
    (bag / 'run_1.mcap').unlink()
    report = repair(bag)
    assert report['missing_files'] == ['run_1.mcap'] and report['files'] == ['run_0.mcap']
    info = bag_info(bag)
    assert info['complete'] is False and 'run_1.mcap' in info['repaired']


@pytest.mark.parametrize('seed', range(3))
def test_a_file_cut_anywhere_keeps_every_chunk_before_the_cut(bag, tmp_path, seed):
    rng = np.random.default_rng(seed)
    file = bag / 'run_0.mcap'
    chunks = chunks_of(file)
    data = file.read_bytes()
    for cut in sorted(rng.integers(9, len(data), 5)):
        trial = tmp_path / ('cut_%d_%d' % (seed, cut))
        shutil.copytree(bag, trial)
        (trial / 'run_0.mcap').write_bytes(data[:cut])
        report = repair(trial)
        kept = sum(sum(c.values()) for start, end, c, _ in chunks if end <= cut)
        (entry,) = [f for f in report['recovered_files'] if f['file'] == 'run_0.mcap'] or [
            {'messages': 0, 'damage': ['removed: nothing read']}]
        assert entry['messages'] == kept, (cut, entry, kept)
        assert entry['damage'], entry                 # the cut is reported
        assert len(decoded(trial)) == kept + 20       # and the second file, whole
        assert bag_info(trial)['complete'] is False


def test_a_flipped_byte_in_a_chunk_loses_that_chunk_only_and_says_what_it_held(bag, tmp_path):
    file = bag / 'run_0.mcap'
    chunks = chunks_of(file)
    assert len(chunks) >= 3, chunks
    data = bytearray(file.read_bytes())
    start, end, counts, (first, last) = chunks[1]
    data[start + 53 + 10] ^= 0x5A          # inside its zstd data (the record head is 53 bytes)
    file.write_bytes(bytes(data))
    # info sees it though the summary still reads.
    info = bag_info(bag)
    assert info['complete'] is False and info['damaged'][0]['file'] == 'run_0.mcap', info
    report = repair(bag)
    (entry,) = report['recovered_files']
    (damage,) = entry['damage']
    assert damage['lost'] == counts and (damage['start_ns'], damage['end_ns']) == (first, last)
    total = 2 * (COUNT + 10)
    assert entry['messages'] + sum(counts.values()) == total - 20
    stamps = decoded(bag)
    assert len(stamps) == total - sum(counts.values())
    assert not [t for _, t in stamps if first <= t <= last]         # that chunk, no other
    repaired = json.loads(bag_info(bag)['repaired'])
    assert repaired['lost']['run_0.mcap'][0]['lost'] == counts


@pytest.mark.parametrize('where', ['magic', 'header', 'index', 'summary'])
def test_a_flipped_byte_outside_the_chunks_loses_no_message(bag, where):
    file = bag / 'run_0.mcap'
    data = bytearray(file.read_bytes())
    chunks = chunks_of(file)
    # The footer (29 bytes and the closing magic) says where the summary starts.
    summary_start = int.from_bytes(data[-37 + 9:-37 + 17], 'little')
    assert chunks[-1][1] < summary_start < len(data) - 37
    # 'index': the channel id of the message index that follows the first chunk.
    offset = {'magic': 2, 'header': 12, 'index': chunks[0][1] + 9,
              'summary': summary_start + 20}[where]
    data[offset] ^= 0xFF
    file.write_bytes(bytes(data))
    report = repair(bag)
    (entry,) = report['recovered_files']
    assert entry['messages'] == 2 * COUNT, entry
    assert len(decoded(bag)) == 2 * (COUNT + 10)


def test_a_killed_file_with_a_damaged_first_chunk_repairs_in_one_json_line(bag):
    # What a recorder killed mid-file leaves, its first chunk damaged at the start of its zstd
    # data: the repair once ended in a ZstdError traceback.
    data = bytearray((bag / 'run_0.mcap').read_bytes())
    start, end, counts, _ = chunks_of(bag / 'run_0.mcap')[0]
    data[start + 53] ^= 0xFF
    cut = chunks_of(bag / 'run_0.mcap')[2][1]
    (bag / 'run_0.mcap').unlink()
    (bag / 'run_2').mkdir()
    (bag / 'run_2' / 'run_2.mcap').write_bytes(bytes(data[:cut]))
    proc = subprocess.run([DSBEAM, 'bag', 'repair', str(bag)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and 'Traceback' not in proc.stderr, proc.stderr
    out = json.loads(proc.stdout)
    (entry,) = out['recovered_files']
    assert entry['truncated'] and any('ZstdError' in d['reason'] or 'CRC' in d['reason']
                                      for d in entry['damage']), entry
    assert not open_parts(bag)
    decoded(bag)                                   # whatever was kept decodes


def test_a_file_beyond_the_size_bound_is_reported_and_left_as_it_is(bag, monkeypatch):
    from dsbeam_control.recording import verify
    monkeypatch.setattr(verify, 'MAX_FILE_BYTES', 1000)      # every file of the bag is larger
    before = (bag / 'run_0.mcap').read_bytes()
    report = repair(bag)
    assert {f['file'] for f in report['damaged_files']} == {'run_0.mcap', 'run_1.mcap'}
    assert 'not checked' in report['damaged_files'][0]['reason']
    assert (bag / 'run_0.mcap').read_bytes() == before and report['recovered_files'] == []
    assert bag_info(bag)['complete'] is False
