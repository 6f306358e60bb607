#!/usr/bin/env python3
"""The two helper processes of the control loop's ceiling (controller_benchmark.py).

``loop_probe.py publish RATE SECONDS [timer|thread [PRIORITY]]``: a bare rclpy node that only
publishes one prefilled RackCommand (the racks of the home configuration) at RATE [Hz] for
SECONDS, from a timer or a deadline thread: the most a Python loop on this executor delivers,
the ceiling the controller is held to.

``loop_probe.py floor RATE SECONDS [PRIORITY]``: a thread that only wakes at absolute deadlines
(no ROS, no work): the periods this machine's scheduler gives any loop, the floor under both.

``loop_probe.py count TOPIC SECONDS``: counts the arrivals on TOPIC (``rack_command``, or
``joint_states``: a driver's cycles) for SECONDS from the first one, in a process of its own,
and prints one JSON line: count, rate, the arrival intervals (p50, p99, max) and how many
exceed 5 ms.
"""

import gc
import json
import sys
import time

import numpy as np


def publish(rate, seconds, loop='timer', priority=0):
    """Publish the home racks at ``rate`` for ``seconds``; print what was published.

    ``loop``: ``timer`` (an rclpy timer on a SingleThreadedExecutor) or ``thread`` (a thread of
    its own that sleeps to absolute deadlines and publishes directly, the executor spinning
    beside it), the two ways the controller can run its cycle; ``priority`` > 0 puts the thread
    that publishes (the loop thread, or the executor's for a timer) under SCHED_FIFO. Prints
    one JSON line: how many were published and the publisher's own periods (p99, max, how many
    exceed 5 ms).
    """
    import rclpy
    from dsbeam_control.controller.loop import DeadlineLoop, set_realtime_priority
    from dsbeam_control.controller.timing import CycleStats
    from dsbeam_control.kinematics import RACK_NAMES, ArmGeometry, rack_lengths_exact
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    from dsbeam_msgs.msg import RackCommand
    rclpy.init()
    node = rclpy.create_node('loop_ceiling_publisher')
    publisher = node.create_publisher(RackCommand, 'rack_command', 100)
    msg = RackCommand(name=list(RACK_NAMES))
    msg.header.frame_id = 'dsbeam_base'
    msg.position = rack_lengths_exact(ArmGeometry.default(), [0.2, 0, 0, 0, 0]).tolist()
    msg.velocity = [0.0] * 6
    msg.acceleration = [0.0] * 6
    stats = CycleStats(1.0 / rate, capacity=int(seconds * rate) + 1000)
    clock = node.get_clock()

    def cycle():
        stats.tick(time.monotonic())
        msg.header.stamp = clock.now().to_msg()
        publisher.publish(msg)
    thread = None
    if loop == 'thread':
        thread = DeadlineLoop(1.0 / rate, cycle, name='probe_loop', priority=priority).start()
        refused = thread.priority_refused
    else:
        node.create_timer(1.0 / rate, cycle)
        refused = set_realtime_priority(priority)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    gc.freeze()          # as the stack's nodes do (node_tools.run_node)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if thread is not None:
            thread.stop()
        print(json.dumps({'published': stats.count + 1, 'loop': loop, 'priority': priority,
                          'priority_refused': refused, **_periods(stats)}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


def _periods(stats):
    """The period figures of a CycleStats as the probes print them."""
    summary = stats.summary()
    return {'period_p99_ms': 1e3 * summary['period_p99_s'],
            'period_max_ms': 1e3 * summary['period_max_s'],
            'periods_over_5ms': summary['stalls']}


def floor(rate, seconds, priority=0):
    """Wake at ``rate`` for ``seconds`` doing nothing; print the periods as JSON."""
    from dsbeam_control.controller.loop import DeadlineLoop
    from dsbeam_control.controller.timing import CycleStats
    stats = CycleStats(1.0 / rate, capacity=int(seconds * rate) + 1000)
    loop = DeadlineLoop(1.0 / rate, lambda: stats.tick(time.monotonic()), name='floor',
                        priority=priority).start()
    time.sleep(seconds)
    loop.stop()
    print(json.dumps({'loop': 'floor', 'priority': priority,
                      'priority_refused': loop.priority_refused, **_periods(stats)}), flush=True)


def count(topic, seconds):
    """Count ``topic`` arrivals for ``seconds`` from the first; print the JSON summary."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    from dsbeam_msgs.msg import RackCommand
    msg_type = {'rack_command': RackCommand, 'joint_states': JointState}[topic]
    rclpy.init()
    node = rclpy.create_node('loop_ceiling_counter')
    arrivals = np.zeros(int(seconds * 2000) + 10)   # preallocated: up to 2 kHz
    n = [0]

    def arrived(_msg):
        if n[0] < len(arrivals):
            arrivals[n[0]] = time.monotonic()
        n[0] += 1
    node.create_subscription(msg_type, topic, arrived, 1000)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    gc.freeze()          # a full collection over the start-up objects would stall the count
    try:
        deadline = time.monotonic() + 60.0 + seconds      # discovery, then the window
        while time.monotonic() < deadline and (n[0] == 0 or
                                               time.monotonic() - arrivals[0] < seconds):
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        times = arrivals[:min(n[0], len(arrivals))]
        times = times[times - times[0] <= seconds] if times.size else times
        gaps = np.diff(times)
        print(json.dumps({
            'count': int(times.size),
            'rate_hz': float((times.size - 1) / (times[-1] - times[0])) if times.size > 1
            else 0.0,
            'interval_p50_ms': 1e3 * float(np.percentile(gaps, 50)) if gaps.size else None,
            'interval_p99_ms': 1e3 * float(np.percentile(gaps, 99)) if gaps.size else None,
            'interval_max_ms': 1e3 * float(gaps.max()) if gaps.size else None,
            'gaps_over_5ms': int(np.sum(gaps > 5e-3))}), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv=None):
    """``publish RATE SECONDS [LOOP [PRIORITY]]``, ``floor ...`` or ``count TOPIC SECONDS``."""
    argv = sys.argv[1:] if argv is None else argv
    if 3 <= len(argv) <= 5 and argv[0] == 'publish' and argv[3:4] in ([], ['timer'], ['thread']):
        publish(float(argv[1]), float(argv[2]), *argv[3:4], *(int(v) for v in argv[4:]))
    elif len(argv) in (3, 4) and argv[0] == 'floor':
        floor(float(argv[1]), float(argv[2]), *(int(v) for v in argv[3:]))
    elif len(argv) == 3 and argv[0] == 'count' and argv[1] in ('rack_command', 'joint_states'):
        count(argv[1], float(argv[2]))
    else:
        print('usage: loop_probe.py publish RATE SECONDS [timer|thread [PRIORITY]] | '
              'floor RATE SECONDS [PRIORITY] | count rack_command|joint_states SECONDS',
              file=sys.stderr)
        return 2
    return 0


if __name__ == '__main__':
    sys.exit(main())
