#!/usr/bin/env python3
"""Soak: the simulator and the controller at 500 Hz under random goals, preemptions and stops.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/soak.py [--minutes 30] [--rate 500]``.
Writes ``results/soak.md`` and ``results/soak.csv`` beside this script (the suite runs a
one-minute version with ``--out`` elsewhere and checks it: tests/test_soak.py).

Every few seconds a random action: a configuration goal at a random speed scaling, followed to
the end (then "reached" is checked at the racks, within 3 encoder counts of the planned rack
target), preempted part-way by the next goal, or stopped part-way. Reported: goals sent,
reached, preempted, stopped, refused (with reasons), the controller's achieved rate, p99 period
and overruns per window (jitter drift = last window against the first), the RSS of every
process at the start and the end (flat: no leak), the largest consistency residual of the
commands, and whether every node is still up.
"""

import argparse
import os
import sys
import time

import numpy as np
from dsbeam_control.spinning import AwakeDeadline, call_with_resend, spin_for

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')


def rss_mib(pid):
    """Resident set size of process ``pid`` [MiB] (from /proc)."""
    with open('/proc/%d/status' % pid) as stream:
        for line in stream:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return float('nan')


class SoakClient:
    """The soak's node: goals out, diagnostics, joint states and commands in."""

    def __init__(self, context):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from dsbeam_msgs.msg import RackCommand
        from dsbeam_msgs.srv import Command, MoveTo
        self.node = rclpy.create_node('soak', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.Command, self.MoveTo = Command, MoveTo
        self.joints, self.diagnostics, self.residuals = None, [], []
        self.commands = 0
        self.node.create_subscription(JointState, 'joint_states', self._on_joints, 10)
        self.node.create_subscription(DiagnosticArray, 'diagnostics', self._on_diag, 10)
        self.node.create_subscription(RackCommand, 'rack_command', self._on_command, 100)
        self.clients = {name: self.node.create_client(srv, path) for name, srv, path in (
            ('move', MoveTo, 'controller/move_to'), ('stop', Command, 'controller/stop'),
            ('enable', Command, 'drive/enable'))}
        from dsbeam_control.controller.node import diagnostic_name
        from dsbeam_control.kinematics import ArmGeometry
        from dsbeam_control.kinematics.racks import ExactRacksFloats
        self.geometry = ArmGeometry.default()
        self._consistency = None
        self._exact = ExactRacksFloats(self.geometry)
        self._diagnostic_name = diagnostic_name('/controller')

    def _on_joints(self, msg):
        self.joints = np.array(msg.position)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == self._diagnostic_name:
                self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def _on_command(self, msg):
        self.commands += 1
        if self.commands % 50 == 0:     # a sample of the stream: residual of its rack sets
            from dsbeam_control.kinematics import configuration_from_racks
            try:
                est = configuration_from_racks(self.geometry, msg.position, validate=False)
                self.residuals.append(abs(est.residual))
            except ValueError:
                self.residuals.append(float('inf'))

    def spin_for(self, seconds):
        """Spin for ``seconds`` of awake time."""
        spin_for(self.executor, seconds, step=0.01)

    def call(self, name, request, timeout=10.0):
        """Call a service (resent after 3 s unanswered); None when no answer in ``timeout``."""
        return call_with_resend(self.executor, self.clients[name], request, timeout, 3.0)[0]

    def follow_to_end(self, response, mark):
        """Whether a started goal ends with every rack within 3 counts of its target.

        The end is the controller's word, not a wall clock: its mode leaves MOVING (reported on
        /diagnostics at every change; ``mark`` is how many reports came before the request), no
        sooner than the planned duration. Then the servos get a second to settle. Both waits are
        in awake time (dsbeam_control.spinning): a stall of the machine is no one's fault.
        """
        start = time.monotonic()
        deadline = AwakeDeadline(10.0 * response.planned_duration + 10.0)    # a hang guard
        ended = False
        while not ended and not deadline.expired():
            self.spin_for(0.05)
            later = self.diagnostics[mark:]
            ended = (time.monotonic() - start >= response.planned_duration and bool(later)
                     and later[-1].get('mode') != 'MOVING')
        target = np.array(response.rack_target)
        settle = AwakeDeadline(1.0)
        while not settle.expired():
            if np.max(np.abs(self.joints - target)) <= 3 * self.geometry.encoder_step:
                return ended
            self.spin_for(0.05)
        return False

    def close(self):
        """Destroy the node."""
        self.executor.shutdown()
        self.node.destroy_node()


def random_goal(rng, geometry):
    """A configuration inside the limits (60 % of the bend limit) and a speed scaling."""
    length = rng.uniform(geometry.length_min + 0.03, geometry.length_max - 0.02)
    kmax = 0.6 * geometry.max_curvature
    a = rng.uniform(-kmax, kmax, 2) * 0.7
    return [length, *a, 0.0, 0.0], float(rng.uniform(0.3, 1.0))


def soak(minutes, rate, seed=0, quiet=True, controller_params=(), driver_params=()):
    """Run the soak; return (summary dict, per-window rows)."""
    import rclpy
    from dsbeam_control.bringup import Stack
    from rclpy.context import Context
    stack = Stack(sim=True, params=['rate:=%.1f' % rate, *controller_params], quiet=quiet,
                  driver_params=driver_params)
    context = Context()
    rclpy.init(context=context)
    client = SoakClient(context)
    rng = np.random.default_rng(seed)
    counts = {'sent': 0, 'reached': 0, 'not_reached': 0, 'preempted': 0, 'stopped': 0,
              'refused': 0, 'no_answer': 0}
    reasons = {}
    rows = []
    try:
        deadline = time.monotonic() + 30.0
        while client.joints is None and time.monotonic() < deadline:
            client.spin_for(0.1)
        pids = {name: child.pid for name, child in zip(stack.names, stack.children,
                                                       strict=True)}
        # Enable until the controller takes a goal (it needs to see the drive status first).
        client.call('enable', client.Command.Request())
        client.spin_for(1.0)
        rss_start = {name: rss_mib(pid) for name, pid in pids.items()}
        start = time.monotonic()
        end = start + 60.0 * minutes
        window_start, window_index = start, 0
        while time.monotonic() < end and stack.alive():
            x, speed = random_goal(rng, client.geometry)
            request = client.MoveTo.Request()
            goal = request.goal
            goal.type = 0
            goal.configuration.length = float(x[0])
            goal.configuration.a = [float(x[1]), float(x[2])]
            goal.configuration.b = [float(x[3]), float(x[4])]
            goal.speed_scaling = speed
            mark = len(client.diagnostics)
            response = client.call('move', request)
            counts['sent'] += 1
            if response is None:
                counts['no_answer'] += 1
                continue
            if not response.success:
                counts['refused'] += 1
                reasons[response.message[:60]] = reasons.get(response.message[:60], 0) + 1
                client.spin_for(0.2)
                continue
            action = rng.choice(['follow', 'follow', 'preempt', 'stop'])
            if action == 'follow':
                counts['reached' if client.follow_to_end(response, mark) else 'not_reached'] += 1
            elif action == 'preempt':
                client.spin_for(rng.uniform(0.05, 0.8) * response.planned_duration)
                counts['preempted'] += 1
            else:
                client.spin_for(rng.uniform(0.05, 0.8) * response.planned_duration)
                client.call('stop', client.Command.Request())
                client.spin_for(0.5)
                counts['stopped'] += 1
            if time.monotonic() - window_start >= 30.0 and client.diagnostics:
                d = client.diagnostics[-1]
                rows.append({
                    'window': window_index, 't_s': round(time.monotonic() - start, 1),
                    'achieved_rate_hz': float(d.get('achieved_rate_hz', 'nan')),
                    'period_p99_ms': 1e3 * float(d.get('period_p99_s', 'nan')),
                    'period_max_ms': 1e3 * float(d.get('period_max_s', 'nan')),
                    'overruns': int(float(d.get('overruns', 0))),
                    **{'rss_%s_mib' % n: round(rss_mib(p), 1) for n, p in pids.items()
                       if os.path.exists('/proc/%d' % p)}})
                window_start, window_index = time.monotonic(), window_index + 1
        alive = stack.alive()
        rss_end = {name: rss_mib(pid) if os.path.exists('/proc/%d' % pid) else float('nan')
                   for name, pid in pids.items()}
        summary = {'minutes': minutes, 'rate_hz': rate, **counts, 'alive': alive,
                   'refusal_reasons': reasons, 'rss_start_mib': rss_start,
                   'rss_end_mib': rss_end, 'commands_received': client.commands,
                   'max_consistency_residual_m': float(max(client.residuals, default=0.0)),
                   'residual_halves_m': [float(max(h, default=0.0)) for h in (
                       client.residuals[:len(client.residuals) // 2],
                       client.residuals[len(client.residuals) // 2:])],
                   'controller_callback_errors': int(client.diagnostics[-1].get(
                       'callback_errors', 0)) if client.diagnostics else None}
        return summary, rows
    finally:
        client.close()
        context.try_shutdown()
        stack.stop()


def report(summary, rows):
    """Markdown text of a soak run."""
    lines = ['Soak: %(minutes)g min at %(rate_hz)g Hz, sim_node + controller; goals sent '
             '%(sent)d: reached %(reached)d, not reached %(not_reached)d, preempted '
             '%(preempted)d, stopped %(stopped)d, refused %(refused)d, unanswered '
             '%(no_answer)d; every node up at the end: %(alive)s.' % summary, '',
             'Largest consistency residual of the command stream (sampled every 50th '
             'command): %.3g m (first half of the run %.3g m, second half %.3g m). Controller '
             'callback errors: %s.' % (summary['max_consistency_residual_m'],
                                       *summary['residual_halves_m'],
                                       summary['controller_callback_errors']),
             '', '| process | RSS start [MiB] | RSS end [MiB] |', '|---|---|---|']
    for name, value in summary['rss_start_mib'].items():
        lines.append('| %s | %.1f | %.1f |' % (name, value, summary['rss_end_mib'][name]))
    if rows:
        lines += ['', '| window | t [s] | rate [Hz] | p99 period [ms] | max period [ms] | '
                  'overruns in the last 60 s of cycles |', '|---|---|---|---|---|---|']
        for r in rows:
            lines.append('| %(window)d | %(t_s)g | %(achieved_rate_hz).1f | %(period_p99_ms).2f '
                         '| %(period_max_ms).2f | %(overruns)d |' % r)
        lines += ['', 'Jitter drift (p99 period, last window against the first): %.2f ms -> '
                  '%.2f ms.' % (rows[0]['period_p99_ms'], rows[-1]['period_p99_ms'])]
    if summary['refusal_reasons']:
        lines += ['', 'Refusals: ' + '; '.join('%s (%d)' % kv for kv in
                                               summary['refusal_reasons'].items())]
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Run the soak and write its results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--minutes', type=float, default=30.0)
    parser.add_argument('--rate', type=float, default=500.0)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', default=RESULTS, help='directory for soak.md and soak.csv')
    parser.add_argument('--controller-param', action='append', default=[], metavar='NAME:=V',
                        help='a controller parameter (repeatable); default: the shipped ones')
    parser.add_argument('--driver-param', action='append', default=[], metavar='NAME:=V',
                        help='a sim_node parameter (repeatable)')
    args = parser.parse_args(argv)
    summary, rows = soak(args.minutes, args.rate, args.seed,
                         controller_params=args.controller_param,
                         driver_params=args.driver_param)
    summary['controller_params'], summary['driver_params'] = (args.controller_param,
                                                              args.driver_param)
    text = report(summary, rows)
    print(text)
    from dsbeam_control.benchmarking import update_readme_section, write_results
    write_results(args.out, 'soak', text, rows or [{'window': -1}])
    if os.path.abspath(args.out) == RESULTS:      # a full run: README quotes it
        update_readme_section('soak', text)
    import json
    with open(os.path.join(args.out, 'soak.json'), 'w') as stream:
        json.dump(summary, stream, indent=1, default=float)
    return 0 if summary['alive'] else 1


if __name__ == '__main__':
    sys.exit(main())
