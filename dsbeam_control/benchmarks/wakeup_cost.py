#!/usr/bin/env python3
"""What a wake-up costs here: the CPU of a 250 Hz loop that does nothing or only publishes.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/wakeup_cost.py [--cycles N]``. Writes
``results/wakeup.md`` and ``results/wakeup.csv`` beside this script.

The nodes' loops wake 250 times a second each and do little per wake-up; what a wake-up itself
costs on a machine, and how much dearer the same work is right after one (caches and branch
predictors cold after the core ran something else or halted), bounds what any rework of the
per-cycle code can save (``doc/performance.md``). Measured in one process, thread CPU time,
side by side in one run: the loop's own wait (a lock acquired with a timeout, as
``DeadlineLoop`` waits) at 250 Hz; the same loop publishing one stream message (the raw bytes
of a six-rack JointState, no subscriber) per wake-up; and the same publish back to back.

A second table times the publish alone (thread CPU time around it, not the wait) after waits
of different lengths: how much dearer the work after a wake-up is depends on how long the
thread, and with it the processor, was idle before it (on a virtual machine the host may give
an idle processor's core to other work meanwhile).
"""

import argparse
import os
import statistics
import sys
import threading
import time

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
PERIOD = 1.0 / 250.0


def _waits(cycles, work):
    """Thread CPU time [s] per cycle of a 250 Hz loop waiting on a lock, doing ``work()``."""
    lock = threading.Lock()
    lock.acquire()                   # never released: every wait times out at its deadline
    deadline = time.monotonic()
    start = time.thread_time()
    for _ in range(cycles):
        deadline += PERIOD
        lock.acquire(True, max(0.0, deadline - time.monotonic()))
        work()
    return (time.thread_time() - start) / cycles


def _after_idle(cycles, idle, work):
    """Thread CPU time [s] of ``work()`` alone, each time after a wait of ``idle`` seconds."""
    lock = threading.Lock()
    lock.acquire()
    spent = 0.0
    for _ in range(cycles):
        lock.acquire(True, idle)
        start = time.thread_time()
        work()
        spent += time.thread_time() - start
    return spent / cycles


IDLES = (0.0005, 0.001, 0.002, 0.004, 0.01, 0.02)   # [s] waits before the work


def _back_to_back(cycles, work):
    start = time.thread_time()
    for _ in range(cycles):
        work()
    return (time.thread_time() - start) / cycles


def main(argv=None):
    """Run the three measurements three times, alternating; print and save the medians."""
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--cycles', type=int, default=1000, help='cycles per measurement')
    args = parser.parse_args(argv)
    if args.cycles < 10:
        parser.error('--cycles must be at least 10, got %d' % args.cycles)
    import platform

    import rclpy
    from dsbeam_control.benchmarking import write_results
    from dsbeam_control.kinematics import RACK_NAMES
    from dsbeam_control.stream_codec import Encoder
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('wakeup_cost')
    try:
        publisher = node.create_publisher(JointState, 'wakeup_cost_probe', 10)
        data = Encoder('', RACK_NAMES).encode(0, 0, [0.1] * 6, [0.0] * 6, [0.0] * 6)

        def publish():
            publisher.publish(data)
        runs = {'wait only': [], 'wait, then one publish': [], 'publish back to back': []}
        idle = {wait: [] for wait in IDLES}
        for k in range(3):
            print('round %d/3' % (k + 1), flush=True)
            runs['wait only'].append(_waits(args.cycles, lambda: None))
            runs['wait, then one publish'].append(_waits(args.cycles, publish))
            runs['publish back to back'].append(_back_to_back(args.cycles, publish))
            for wait in IDLES:     # fewer cycles of the long waits: each round about 7 s
                idle[wait].append(_after_idle(max(10, int(args.cycles * min(1.0, 0.004 / wait))),
                                              wait, publish))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    median = {name: statistics.median(values) * 1e6 for name, values in runs.items()}
    after = median['wait, then one publish'] - median['wait only']
    lines = ['Wake-up cost (%s, Python %s, %s, %d cores): thread CPU time per cycle, medians '
             'of 3 rounds of %d cycles, side by side in one run.' % (
                 platform.machine(), platform.python_version(), time.strftime('%Y-%m-%d'),
                 os.cpu_count(), args.cycles), '',
             '| loop | CPU per cycle [us] |', '|---|---|']
    lines += ['| %s | %.1f |' % (name, value) for name, value in median.items()]
    lines += ['', 'One publish right after a wake-up: %.1f us, %.1f times its cost back to back '
              '(%.1f us); a wake-up alone: %.1f us, at 250 Hz %.3f of a core.' % (
                  after, after / median['publish back to back'],
                  median['publish back to back'], median['wait only'],
                  median['wait only'] * 1e-6 / PERIOD)]
    alone = {wait: statistics.median(values) * 1e6 for wait, values in idle.items()}
    back = median['publish back to back']
    lines += ['', 'The publish alone (thread CPU time around it) after a wait of each length, '
              'medians of the 3 rounds:', '',
              '| wait before it [ms] | publish [us] | times its cost back to back |',
              '|---|---|---|']
    lines += ['| %g | %.1f | %.1f |' % (wait * 1e3, value, value / back)
              for wait, value in alone.items()]
    text = '\n'.join(lines) + '\n'
    print(text)
    write_results(RESULTS, 'wakeup', text, [
        {'loop': name, 'round': k + 1, 'cpu_per_cycle_s': v}
        for name, values in runs.items() for k, v in enumerate(values)] + [
        {'loop': 'publish after a %g ms wait' % (wait * 1e3), 'round': k + 1,
         'cpu_per_cycle_s': v} for wait, values in idle.items() for k, v in enumerate(values)])
    return 0


if __name__ == '__main__':
    sys.exit(main())
