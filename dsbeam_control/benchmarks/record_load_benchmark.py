#!/usr/bin/env python3
"""Recording under load: the real stack's streams into bags beside two busy loops, losses counted.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/record_load_benchmark.py [--seconds 60]``.
Writes ``results/record_load.md`` and ``.csv`` beside this script and the section
``record-load`` of ``dsbeam_control/doc/recording.md`` (with the default ``--out``).

The stack (sim_node and controller, default rates: 250 Hz ``joint_states`` and
``rack_command``) runs in a namespace of its own with the arm moving back and forth; two busy
loops (``python3 -c 'while True: pass'``, each in its own session) load both cores. Beside it
run two recorders, ``dsbeam record`` with 30 s files and with ``--split-seconds 2``, and a
separate counting process that subscribes to both streams and notes every header stamp it
receives. After ``--seconds`` the recorders stop (SIGINT); each bag is read back (rosbags) and
compared, stamp by stamp, with what the counting process received over the window both
recorded: the loss is what the counter has and the bag lacks. The bag's own account of its
losses (``dsbeam bag info``: ``complete``, ``losses``) is shown beside it, and must not claim
less than was lost. Target (issue 24): at most 0.1 % lost, with and without splitting.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
NAMESPACE = '/record_load'
TOPICS = ('joint_states', 'rack_command')
TARGET = 0.001
COUNTER = r'''
import json, sys, time
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from dsbeam_msgs.msg import RackCommand
rclpy.init()
node = rclpy.create_node('stream_counter', namespace=sys.argv[1])
stamps = {'joint_states': [], 'rack_command': []}
qos = QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE)
for topic, kind in (('joint_states', JointState), ('rack_command', RackCommand)):
    node.create_subscription(kind, topic, lambda m, t=topic: stamps[t].append(
        m.header.stamp.sec * 1000000000 + m.header.stamp.nanosec), qos)
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
json.dump(stamps, open(sys.argv[3], 'w'))
'''


def _session(argv, **kwargs):
    return subprocess.Popen(argv, start_new_session=True, **kwargs)


def _stop(proc, sig=signal.SIGINT, timeout=60):
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def bag_stamps(bag):
    """{topic: [header stamp ns]} of the two streams in ``bag``, read by rosbags."""
    from dsbeam_control.recording.types import typestore
    from rosbags.rosbag2 import Reader
    store = typestore()
    out = {t: [] for t in TOPICS}
    with Reader(bag) as reader:
        wanted = [c for c in reader.connections if c.topic.rsplit('/', 1)[-1] in TOPICS]
        for connection, _, data in reader.messages(connections=wanted):
            msg = store.deserialize_cdr(data, connection.msgtype)
            out[connection.topic.rsplit('/', 1)[-1]].append(
                msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
    return out


def compare(counted, recorded):
    """Per topic: messages in the common window, lost by the bag, and the fraction."""
    out = {}
    for topic in TOPICS:
        have = set(recorded[topic])
        if not have:
            out[topic] = {'window': 0, 'lost': None, 'fraction': None}
            continue
        low, high = min(have), max(have)
        window = [s for s in counted[topic] if low <= s <= high]
        lost = sum(1 for s in window if s not in have)
        out[topic] = {'window': len(window), 'lost': lost,
                      'fraction': lost / len(window) if window else None}
    return out


def _move_back_and_forth(stop_at):
    """Keep the arm moving (dsbeam move in the namespace) until ``stop_at`` (monotonic)."""
    from shutil import which
    lengths = (0.26, 0.2)
    k = 0
    while time.monotonic() < stop_at:
        subprocess.run([which('dsbeam'), 'move', '--namespace', NAMESPACE, '--length',
                        str(lengths[k % 2]), '--a', '0', '0', '--b', '0', '0', '--timeout',
                        str(max(1.0, min(20.0, stop_at - time.monotonic())))],
                       capture_output=True, timeout=120)
        k += 1


def run(seconds, scratch):
    """One loaded recording; returns the figures."""
    from shutil import which

    from dsbeam_control.bringup import Stack
    from dsbeam_control.recording.info import bag_info
    loops = [_session([sys.executable, '-c', 'while True: pass']) for _ in range(2)]
    stack = Stack(sim=True, quiet=True, namespace=NAMESPACE,
                  params=['tracking_tolerance:=0.01', 'feedback_timeout:=1.0',
                          'drive_status_timeout:=2.0'], driver_params=['watchdog_timeout:=3.0'])
    recorders, counter = {}, None
    try:
        time.sleep(5.0)                                   # the stack comes up (discovery)
        subprocess.run([which('dsbeam'), 'enable', '--namespace', NAMESPACE],
                       capture_output=True, timeout=60)
        counts_file = os.path.join(scratch, 'counted.json')
        counter = _session([sys.executable, '-c', COUNTER, NAMESPACE, str(seconds + 20.0),
                            counts_file])
        for name, split in (('split_30s', '30'), ('split_2s', '2')):
            recorders[name] = _session(
                [which('dsbeam'), 'record', os.path.join(scratch, name), '--namespace',
                 NAMESPACE, '--topics', *TOPICS, '--split-seconds', split],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(5.0)                                   # every reader matched
        started = time.monotonic()
        _move_back_and_forth(started + seconds)
        load = os.getloadavg()[0]
        summaries = {}
        for name, proc in recorders.items():
            _stop(proc)
            summaries[name] = proc.stderr.read().strip().splitlines()
        counter.wait(timeout=seconds + 60)
        with open(counts_file) as f:
            counted = json.load(f)
    finally:
        for proc in [*recorders.values(), *loops] + ([counter] if counter else []):
            _stop(proc, signal.SIGKILL if proc in loops else signal.SIGINT)
        stack.stop()
    figures = {'seconds': seconds, 'load_average': round(load, 1),
               'counted': {t: len(counted[t]) for t in TOPICS}}
    for name in recorders:
        bag = os.path.join(scratch, name)
        result = compare(counted, bag_stamps(bag))
        info = bag_info(bag)
        claimed = {t.rsplit('/', 1)[-1]: v['lost'] for t, v in info['losses'].items()}
        figures[name] = {'files': len(info['files']), 'complete_claimed': info['complete'],
                         'lost_claimed': claimed, **{t: result[t] for t in TOPICS}}
    return figures


def metadata_cost(files=120, repeats=5):
    """[ms] to write one metadata.yaml listing ``files`` files: libyaml, and ruamel's emitter.

    The recorder rewrites it at every split, on its executor; the list grows with the
    recording. Both emitters get the same document (what ``write_metadata`` builds).
    """
    import io

    import yaml
    from ruamel.yaml import YAML
    document = {'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': 'mcap',
        'relative_file_paths': ['run_%d.mcap' % i for i in range(files)],
        'files': [{'path': 'run_%d.mcap' % i,
                   'starting_time': {'nanoseconds_since_epoch': 10**18 + i * 2 * 10**9},
                   'duration': {'nanoseconds': 2 * 10**9}, 'message_count': 1000}
                  for i in range(files)],
        'topics_with_message_count': [{'topic_metadata': {
            'name': '/record_load/' + t, 'type': 'sensor_msgs/msg/JointState',
            'serialization_format': 'cdr', 'offered_qos_profiles': [{
                'history': 'unknown', 'depth': 0, 'reliability': 'reliable',
                'durability': 'volatile'}]}, 'message_count': 1000 * files} for t in TOPICS]}}
    ruamel = YAML(typ='safe')
    ruamel.default_flow_style = False
    out = {}
    for name, dump in (('libyaml', lambda s: yaml.dump(document, s, Dumper=yaml.CSafeDumper,
                                                         default_flow_style=False)),
                       ('ruamel', lambda s: ruamel.dump(document, s))):
        best = float('inf')
        for _ in range(repeats):
            started = time.perf_counter()
            dump(io.StringIO())
            best = min(best, time.perf_counter() - started)
        out[name] = round(best * 1e3, 1)
    return out


def report(figures):
    """The doc text of one run."""
    lines = ['| recording under load (%g s, load average %.1f on 2 cores) | bag files | '
             'joint_states lost | rack_command lost | the bag says |' % (
                 figures['seconds'], figures['load_average']),
             '| --- | --- | --- | --- | --- |']
    for name in ('split_30s', 'split_2s'):
        f = figures[name]
        cells = []
        for topic in TOPICS:
            r = f[topic]
            cells.append('%d of %d (%.3f %%)' % (r['lost'], r['window'], 100 * r['fraction'])
                         if r['fraction'] is not None else 'nothing recorded')
        said = ('complete' if f['complete_claimed'] else 'lost %s' % ', '.join(
            '%s %d' % (t, n) for t, n in sorted(f['lost_claimed'].items())) or 'incomplete')
        lines.append('| `dsbeam record --split-seconds %s` | %d | %s | %s | %s |' % (
            name.split('_')[1].rstrip('s'), f['files'], cells[0], cells[1], said))
    cost = figures['metadata_ms_120_files']
    lines += ['', 'metadata.yaml of 120 files (rewritten at every split, on the recorder\'s '
              'executor): %.1f ms with libyaml (used), %.1f ms with ruamel\'s emitter, best '
              'of 5 side by side' % (cost['libyaml'], cost['ruamel'])]
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Run the loaded recording and write the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--out', default=RESULTS, help='directory for record_load.md and .csv')
    args = parser.parse_args(argv)
    from dsbeam_control.benchmarking import update_readme_section, write_results
    with tempfile.TemporaryDirectory() as scratch:
        figures = run(args.seconds, scratch)
    figures['metadata_ms_120_files'] = metadata_cost()
    text = report(figures)
    print(text)
    print(json.dumps(figures, indent=1))
    rows = [{'recorder': name, 'topic': t, **figures[name][t]}
            for name in ('split_30s', 'split_2s') for t in TOPICS]
    write_results(args.out, 'record_load', text, rows)
    if os.path.abspath(args.out) == RESULTS:
        update_readme_section('record-load', text)
    worst = max((figures[n][t]['fraction'] or 0.0) for n in ('split_30s', 'split_2s')
                for t in TOPICS)
    return 0 if worst <= TARGET else 1


if __name__ == '__main__':
    sys.exit(main())
