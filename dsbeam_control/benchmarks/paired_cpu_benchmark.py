#!/usr/bin/env python3
"""Two arms at once, their CPU paired window by window: one process against two, or a baseline.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/paired_cpu_benchmark.py [--baseline REF]
[--windows N] [--seconds S] [--quick]``. Writes ``results/paired_one_process.md`` and ``.csv``
(without ``--baseline``) or ``results/paired_baseline.md`` and ``.csv`` beside this script, and
the section between the ``paired-one-process`` or ``paired-baseline`` markers of
dsbeam_control/doc/performance.md.

Two arms run at once, each in a namespace of its own, drives enabled, and are measured over the
same windows (S s each, N per phase), holding and then both moving between the same two goals:
each window gives each arm's CPU (its processes and their children, from /proc) and their
ratio, so a machine that speeds up or slows down from one minute to the next moves both alike
(this machine's speed moves by more than the difference between single runs of either, see
``cpu_benchmark.py``). Beside it the wake-ups per second of each arm's threads by kind (as
``cpu_benchmark.py`` counts them), moving. Each arm's neighbour is the other arm: both run with
one more arm beside them than a lone arm would.

- Without ``--baseline``: this tree's sim_node and controller as two processes (``/first``, as
  ``ros2 run`` starts them) against both nodes in one process (``/second``, ``sim_arm``,
  ``bringup --sim --one-process``).
- With ``--baseline REF``: REF's two processes (taken out of git, as ``cpu_benchmark.py`` does)
  against this tree's two processes.
"""

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import threading
import time

from dsbeam_control.benchmarking import GOALS, update_readme_section, write_results
from dsbeam_control.bringup import share

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
sys.path.insert(0, HERE)
import cpu_benchmark  # noqa: E402 - the arms and the /proc readings of the CPU benchmark


class OneProcessArm:
    """sim_arm of this tree in ``namespace``: ``cpu_benchmark.Arm``'s readings, one process."""

    def __init__(self, namespace):
        code = ('import sys; sys.path[:0] = %r; from dsbeam_sim_node.sim_node import main_arm; '
                'main_arm()' % cpu_benchmark.tree_paths())
        argv = [sys.executable, '-c', code, '--ros-args', '-r', '__ns:=' + namespace,
                '--params-file', share('dsbeam_sim_node', 'config', 'sim_node.yaml'),
                '--params-file', share('dsbeam_control', 'config', 'controller.yaml')]
        self.procs = {'sim_arm': subprocess.Popen(argv, stdout=subprocess.DEVNULL,
                                                  stderr=subprocess.DEVNULL,
                                                  start_new_session=True)}

    def cpu(self):
        """CPU seconds so far of the process and its children."""
        return {name: cpu_benchmark.tree_cpu_seconds(p.pid) for name, p in self.procs.items()}

    def wakeups(self):
        """:func:`cpu_benchmark.tree_wakeups` of the process."""
        return {name: cpu_benchmark.tree_wakeups(p.pid) for name, p in self.procs.items()}

    stop = cpu_benchmark.Arm.stop


ARMS = ('/first', '/second')


def _total(readings):
    return sum(readings.values())


def _move_both(client, stop):
    """Both arms to the goals in turn, each goal followed to the longer planned end."""
    k = 0
    while not stop.is_set():
        plans = [client.move(ns, GOALS[k % 2]) for ns in ARMS]
        k += 1
        stop.wait(max([p[0] for p in plans if p] or [0.4]) + 0.1)


def measure(arms, client, phase, windows, seconds):
    """Per window: {arm: CPU fraction of one core}; and the moving phase's wake-ups."""
    stop = threading.Event()
    mover = None
    if phase == 'moving':
        mover = threading.Thread(target=_move_both, args=(client, stop), daemon=True)
        mover.start()
        time.sleep(1.0)           # the first moves under way
    rows, wakes = [], {}
    try:
        before_wakes = {ns: arm.wakeups() for ns, arm in arms.items()}
        t_wakes = time.monotonic()
        for w in range(windows):
            before, t0 = {ns: _total(arm.cpu()) for ns, arm in arms.items()}, time.monotonic()
            if mover is None:
                client.ros.spin_until(lambda: False, seconds)
            else:
                time.sleep(seconds)
            elapsed = time.monotonic() - t0
            row = {ns: (_total(arm.cpu()) - before[ns]) / elapsed for ns, arm in arms.items()}
            rows.append(row)
            print('%s, window %d/%d: first %.3f, second %.3f cores (ratio %.3f)' % (
                phase, w + 1, windows, row['/first'], row['/second'],
                row['/second'] / row['/first']), flush=True)
        elapsed = time.monotonic() - t_wakes
        for ns, arm in arms.items():
            after = arm.wakeups()
            rates = {}
            for name in after:
                for kind, rate in cpu_benchmark.wakeups_per_second(
                        before_wakes[ns][name], after[name], elapsed).items():
                    rates[kind] = rates.get(kind, 0.0) + rate
            wakes[ns] = rates
    finally:
        stop.set()
        if mover is not None:
            mover.join(timeout=20.0)
    return rows, wakes


def main(argv=None):
    """Start both arms, measure holding and moving; print and save the figures."""
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--baseline', metavar='REF',
                        help='git ref whose two processes the first arm runs (default: this '
                        'tree\'s two processes against its one process)')
    parser.add_argument('--windows', type=int, default=6, help='windows per phase (default 6)')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='seconds per window (default 10)')
    parser.add_argument('--quick', action='store_true',
                        help='2 windows of 3 s (a check of the script; nothing is written)')
    args = parser.parse_args(argv)
    if args.quick:
        args.windows, args.seconds = 2, 3.0
    if args.windows < 1 or not args.seconds > 0:
        parser.error('--windows must be at least 1 and --seconds > 0, got %d and %g'
                     % (args.windows, args.seconds))
    if args.baseline:
        labels = ('%s, two processes' % args.baseline, 'this tree, two processes')
    else:
        labels = ('two processes', 'one process')
    client = cpu_benchmark.Client()
    arms = {}
    with tempfile.TemporaryDirectory() as work:
        try:
            first = (cpu_benchmark.extract(args.baseline, work) if args.baseline
                     else cpu_benchmark.tree_paths())
            arms['/first'] = cpu_benchmark.Arm(first, '/first')
            arms['/second'] = (cpu_benchmark.Arm(cpu_benchmark.tree_paths(), '/second')
                               if args.baseline else OneProcessArm('/second'))
            for ns in ARMS:
                client.enable(ns)
            client.ros.spin_until(lambda: False, 2.0)
            results = {phase: measure(arms, client, phase, args.windows, args.seconds)
                       for phase in ('holding', 'moving')}
        finally:
            for arm in arms.values():
                arm.stop()
            client.close()
    text = report(results, args, labels)
    print(text)
    if not args.quick:
        stem = 'paired_baseline' if args.baseline else 'paired_one_process'
        write_results(RESULTS, stem, text, [
            {'phase': phase, 'window': w + 1, 'first': labels[0], 'first_cores': row['/first'],
             'second': labels[1], 'second_cores': row['/second']}
            for phase, (rows, _) in results.items() for w, row in enumerate(rows)])
        update_readme_section(stem.replace('_', '-'), text)
    return 0


def report(results, args, labels):
    """The tables of a run; ``labels``: the names of the first and the second arm."""
    lines = ['Two arms at once, paired window by window: %s against %s (%s, Python %s, %s, %d '
             'cores); %d windows of %g s per phase; fractions of one core, medians over the '
             'windows; the ratio (second to first) is the median of the windows\' ratios.' % (
                 labels[0], labels[1], platform.machine(), platform.python_version(),
                 time.strftime('%Y-%m-%d %H:%M'), os.cpu_count(), args.windows, args.seconds),
             '', '| phase | %s | %s | ratio | ratio range |' % labels, '|---|---|---|---|---|']
    for phase, (rows, _) in results.items():
        ratios = [r['/second'] / r['/first'] for r in rows]
        lines.append('| %s | %.3f | %.3f | **%.2f** | %.2f to %.2f |' % (
            phase, statistics.median(r['/first'] for r in rows),
            statistics.median(r['/second'] for r in rows), statistics.median(ratios),
            min(ratios), max(ratios)))
    lines += ['', 'Wake-ups per second while moving (voluntary context switches, from /proc; '
              'the kinds of cpu_benchmark.py):', '',
              '| arm | ' + ' | '.join(kind for kind, _ in cpu_benchmark.WAKE_KINDS)
              + ' | total |', '|---|' + '---|' * (len(cpu_benchmark.WAKE_KINDS) + 1)]
    for ns, label in zip(ARMS, labels, strict=True):
        rates = results['moving'][1][ns]
        lines.append('| %s | %s | **%.0f** |' % (
            label, ' | '.join('%.0f' % rates.get(kind, 0.0)
                              for kind, _ in cpu_benchmark.WAKE_KINDS), sum(rates.values())))
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
