#!/usr/bin/env python3
"""Two arms started one after the other: do their streams stall, and where.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/startup_stall_check.py [--trials N]``.
Writes ``results/startup_stall.md`` and ``results/startup_stall.csv`` beside this script.

Each trial starts one arm (sim_node and controller, this tree, as ``cpu_benchmark.py`` starts
them), enables its drives, then a second arm in another namespace, and enables that one too,
while this process takes both arms' ``rack_command`` and ``joint_states`` (best effort: no
acknowledgements of its own). Every gap over 5 periods of 4 ms between two stamps of a
stream is listed with when it began after each arm's start, and what the node's loop threads
were doing then: each node runs ``stall_watch.py``, whose faulthandler dumps every thread's
stack when no Python thread of the process could run for 150 ms (a thread blocked in C with
the interpreter lock).
"""

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
PERIOD = 1.0 / 250.0
STREAMS = ('rack_command', 'joint_states')
GAP = 5.0            # [periods] a gap listed


class Watcher:
    """Both streams of some arms, taken by a thread of this process: stamps [s] per stream."""

    def __init__(self, node, namespaces):
        from dsbeam_control.polled import PolledSubscription
        from dsbeam_control.stream_codec import Decoder
        from sensor_msgs.msg import JointState

        from dsbeam_msgs.msg import RackCommand
        types = {'rack_command': RackCommand, 'joint_states': JointState}
        self.node = node
        self.subs = {(ns, t): PolledSubscription(node, types[t], ns + '/' + t, 1000, raw=True,
                                                 reliable=False)
                     for ns in namespaces for t in STREAMS}
        self.stamps = {key: [] for key in self.subs}
        decoders = {key: Decoder() for key in self.subs}
        self._stop = threading.Event()

        def take():
            while not self._stop.wait(0.05):
                for key, sub in self.subs.items():
                    sub.take(lambda raw, info, key=key: self.stamps[key].append(
                        decoders[key](raw).stamp))
        self._thread = threading.Thread(target=take, name='stall_watcher', daemon=True)
        self._thread.start()

    def close(self):
        """Stop taking; destroy the subscriptions."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for sub in self.subs.values():
            self.node.destroy_subscription(sub.subscription)


def trial(client, paths, k, work):
    """One trial: (rows of the gaps, the number of streams watched)."""
    import cpu_benchmark
    import stall_watch
    namespaces = ('/first_%d' % k, '/second_%d' % k)
    watcher = Watcher(client.ros.node, namespaces)
    started, arms, dumps = {}, [], {}
    try:
        for ns in namespaces:
            for name in cpu_benchmark.NODES:
                dumps[(ns, name)] = os.path.join(work, '%s_%s.txt' % (ns.strip('/'), name))
            started[ns] = time.time()
            arms.append(cpu_benchmark.Arm(paths, ns, preload=lambda name, ns=ns: (
                'import stall_watch; stall_watch.install(%r)' % dumps[(ns, name)])))
            client.enable(ns)
        client.ros.spin_until(lambda: False, 2.0)
    finally:
        for arm in arms:
            arm.stop()
        watcher.close()
    owner = {'rack_command': 'controller', 'joint_states': 'sim_node'}
    rows = []
    for (ns, stream), stamps in watcher.stamps.items():
        where = '; '.join(sorted({f for d in stall_watch.loop_frames(
            _read(dumps[(ns, owner[stream])])) for f in d})) or '-'
        for i in range(1, len(stamps)):
            gap = (stamps[i] - stamps[i - 1]) / PERIOD
            if gap > GAP:
                rows.append({'trial': k + 1, 'arm': ns.rsplit('_', 1)[0], 'stream': stream,
                             'gap_periods': gap,
                             'after_first_start_s': stamps[i - 1] - started[namespaces[0]],
                             'after_second_start_s': stamps[i - 1] - started[namespaces[1]],
                             'loop_threads_blocked_in': where})
    return rows, len(watcher.stamps)


def _read(path):
    return open(path).read() if os.path.exists(path) else ''


def report(args, rows, watched):
    """The results as markdown."""
    import platform
    long = [r for r in rows if r['gap_periods'] > 50]
    lines = ['Two arms started one after the other, %d trials (%s, Python %s, %s, %d cores): '
             'each stream\'s gaps over %.0f periods of 4 ms, from the arms\' start-up to 2 s '
             'after the second was enabled; %d streams watched, %d gaps, %d of them over 50 '
             'periods (median %.1f periods).' % (
                 args.trials, platform.machine(), platform.python_version(),
                 time.strftime('%Y-%m-%d'), os.cpu_count(), GAP, watched, len(rows), len(long),
                 statistics.median(r['gap_periods'] for r in long) if long else float('nan')),
             '', '| trial | arm | stream | gap [periods] | began after the first arm\'s '
             'start [s] | after the second\'s [s] | where its loop threads were blocked |',
             '|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append('| %d | %s | %s | %.1f | %.2f | %.2f | %s |' % (
            r['trial'], r['arm'], r['stream'], r['gap_periods'], r['after_first_start_s'],
            r['after_second_start_s'], r['loop_threads_blocked_in']))
    lines += ['', 'Where: the innermost frame of each loop thread of the stream\'s node (its '
              'servo or control loop, its periodic tasks) that was not waiting for its '
              'deadline when faulthandler found no Python thread of the process able to run '
              'for 150 ms, over the trial; "-" when none was found.']
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Run the trials; print and save the results."""
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--trials', type=int, default=10, help='start-ups of two arms')
    args = parser.parse_args(argv)
    if args.trials < 1:
        parser.error('--trials must be at least 1, got %d' % args.trials)
    sys.path.insert(0, HERE)
    import cpu_benchmark
    from dsbeam_control.benchmarking import write_results
    paths = cpu_benchmark.tree_paths()
    client = cpu_benchmark.Client()
    rows, watched = [], 0
    try:
        with tempfile.TemporaryDirectory(prefix='dsbeam_stall_') as work:
            for k in range(args.trials):
                found, n = trial(client, paths, k, work)
                rows += found
                watched += n
                print('trial %d/%d: %s' % (k + 1, args.trials, ', '.join(
                    '%s %s %.1f' % (r['arm'], r['stream'], r['gap_periods']) for r in found)
                    or 'no gap over %.0f periods' % GAP), flush=True)
    finally:
        client.close()
    text = report(args, rows, watched)
    print(text)
    write_results(RESULTS, 'startup_stall', text, rows)
    return 0


if __name__ == '__main__':
    sys.exit(main())
