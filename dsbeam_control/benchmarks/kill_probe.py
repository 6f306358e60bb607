#!/usr/bin/env python3
"""Probe: kill -9 of the controller mid-motion; when sim_node judged its watchdog, when it was seen.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/kill_probe.py [--runs 8] [--busy-loops 2]``.
Prints one JSON line per run and a summary; writes nothing else.

Each run starts sim_node (watchdog 1 s) and the controller in a namespace of their own, enables
the drives, moves the arm at full rack speed, kills the controller (SIGKILL) and records, from
this process, the first drive status that says the watchdog tripped: its stamp (when sim_node
judged) and its arrival here (when a reader saw it), both against the kill. A late judgement
and a stale status are thus told apart (issue 24, part 4). ``--busy-loops`` runs that many
``python3 -c 'while True: pass'`` in their own sessions meanwhile.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

NAMESPACE = '/kill_probe'


def _move(node, executor, length, timeout=30.0):
    from dsbeam_control.spinning import call_with_resend

    from dsbeam_msgs.srv import MoveTo
    client = node.create_client(MoveTo, 'controller/move_to')
    request = MoveTo.Request()
    request.goal.type = 0
    request.goal.configuration.length = length
    request.goal.speed_scaling = 1.0
    response = call_with_resend(executor, client, request, timeout, 3.0)[0]
    node.destroy_client(client)
    return response


def one_run(context):
    """One kill; the figures [s] after it."""
    import rclpy
    from dsbeam_control.bringup import Stack
    from dsbeam_control.spinning import spin_for, spin_until
    from rclpy.executors import SingleThreadedExecutor

    from dsbeam_msgs.msg import DriveStatus
    from dsbeam_msgs.srv import Command
    stack = Stack(sim=True, quiet=True, namespace=NAMESPACE,
                  params=['tracking_tolerance:=0.01', 'feedback_timeout:=1.0',
                          'drive_status_timeout:=2.0'], driver_params=['watchdog_timeout:=1.0'])
    node = rclpy.create_node('kill_probe', namespace=NAMESPACE, context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    status = []
    node.create_subscription(DriveStatus, 'drive_status',
                             lambda m: status.append((time.monotonic(), m)), 50)
    try:
        from dsbeam_control.spinning import call_with_resend
        enable = node.create_client(Command, 'drive/enable')
        if not spin_until(executor, lambda: status, 60.0):
            raise RuntimeError('no drive status within 60 s')
        answer = call_with_resend(executor, enable, Command.Request(), 30.0, 3.0)[0]
        if answer is None or not answer.success:
            raise RuntimeError('enable failed: %s' % (answer and answer.message))
        spin_for(executor, 2.0)                      # the controller sees the drives enabled
        if not (_move(node, executor, 0.34) or _move(node, executor, 0.34)).success:
            raise RuntimeError('the move was refused')
        spin_for(executor, 1.0)                      # at full rack speed by now
        controller = stack.children[stack.names.index('controller')]
        kill_mono, kill_wall = time.monotonic(), time.time_ns()
        os.killpg(controller.pid, signal.SIGKILL)
        spin_until(executor, lambda: any(m.watchdog_tripped for _, m in status), 10.0)
        tripped = [(t, m) for t, m in status if m.watchdog_tripped]
        if not tripped:
            return {'tripped': False}
        seen, msg = tripped[0]
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        return {'tripped': True, 'judged_after_kill_s': round((stamp - kill_wall) * 1e-9, 4),
                'seen_after_kill_s': round(seen - kill_mono, 4), 'message': msg.message}
    finally:
        executor.shutdown()
        node.destroy_node()
        stack.stop()


def main(argv=None):
    """Run the probe ``--runs`` times and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--runs', type=int, default=8)
    parser.add_argument('--busy-loops', type=int, default=2)
    args = parser.parse_args(argv)
    import rclpy
    from rclpy.context import Context
    loops = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                              start_new_session=True) for _ in range(args.busy_loops)]
    results = []
    try:
        for k in range(args.runs):
            context = Context()
            rclpy.init(context=context)
            try:
                results.append(one_run(context))
            finally:
                context.try_shutdown()
            print(json.dumps({'run': k + 1, **results[-1]}), flush=True)
    finally:
        for loop in loops:
            os.killpg(loop.pid, signal.SIGKILL)
            loop.wait(timeout=10)
    judged = [r['judged_after_kill_s'] for r in results if r['tripped']]
    lag = [r['seen_after_kill_s'] - r['judged_after_kill_s'] for r in results if r['tripped']]
    print(json.dumps({'runs': len(results), 'tripped': len(judged),
                      'judged_after_kill_s': [min(judged, default=None),
                                              max(judged, default=None)],
                      'seen_after_judged_s_max': max(lag, default=None),
                      'busy_loops': args.busy_loops}))
    return 0 if len(judged) == len(results) else 1


if __name__ == '__main__':
    sys.exit(main())
