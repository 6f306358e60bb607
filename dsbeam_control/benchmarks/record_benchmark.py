#!/usr/bin/env python3
"""Recording: 1 kHz joint_states plus the 1 kHz rack command stream into a bag, nothing lost.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/record_benchmark.py [--minutes 10]``.
Writes ``results/record.md`` and ``results/record.csv`` beside this script and the section
``record`` of ``dsbeam_control/doc/recording.md`` (with the default ``--out``).

1. Lossless run: this process publishes ``joint_states`` (sensor_msgs/JointState) and
   ``rack_command`` (dsbeam_msgs/RackCommand) at 1 kHz each (a timer sends what is due),
   counting every message it publishes, while ``recorder`` (a child process, the one
   ``dsbeam record`` runs) records the namespace to a bag in 30 s files. At the end the bag's
   counts (rosbags reads it) are compared to the publisher's counters; the recorder's CPU is
   read from /proc.
2. Kill run: the same for ``--kill-seconds`` (default 60), the recorder killed with SIGKILL at
   75 % of it, then ``repair``: the messages lost are reported in seconds of the streams.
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
NAMESPACE = '/record_benchmark'
TOPICS = ('joint_states', 'rack_command')


def cpu_seconds(pid):
    """User plus system CPU time of process ``pid`` so far [s] (from /proc)."""
    with open('/proc/%d/stat' % pid) as stream:
        fields = stream.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class CountingSource:
    """A node publishing both streams from one timer at ``rate``, counting what it sends."""

    def __init__(self, context, rate):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from dsbeam_msgs.msg import RackCommand
        racks = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']
        self.node = rclpy.create_node('record_source', namespace=NAMESPACE, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.joint = JointState(name=racks, position=[0.2] * 6, velocity=[0.0] * 6)
        self.command = RackCommand(name=racks, position=[0.2] * 6, velocity=[0.0] * 6,
                                   acceleration=[0.0] * 6)
        # A reliable KEEP_LAST writer drops what its history overwrites before the reader
        # acknowledged it: the history covers a burst and a starved recorder's late ACKs.
        self.publishers = [self.node.create_publisher(JointState, 'joint_states', 1000),
                           self.node.create_publisher(RackCommand, 'rack_command', 1000)]
        self.sent = 0
        self.rate = rate
        self.started = None
        self.node.create_timer(1.0 / rate, self._tick)

    def start(self):
        """Start publishing."""
        self.started = time.monotonic()

    def stop(self):
        """Stop publishing."""
        self.started = None

    def _tick(self):
        # rclpy's timer falls short of 1 kHz here: a tick sends what is due since the start
        # (at most 50 per stream), so the streams average the rate however late ticks come.
        if self.started is None:
            return
        due = min(50, int((time.monotonic() - self.started) * self.rate) - self.sent)
        for _ in range(due):
            stamp = self.node.get_clock().now().to_msg()
            self.joint.header.stamp = self.command.header.stamp = stamp
            self.publishers[0].publish(self.joint)
            self.publishers[1].publish(self.command)
            self.sent += 1

    def spin_for(self, seconds):
        """Spin for ``seconds``."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def wait_subscribed(self, timeout=60.0):
        """Spin until the recorder matched both writers; return whether it did."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(p.get_subscription_count() >= 1 for p in self.publishers):
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return False


def _start_recorder(bag):
    from dsbeam_control.bringup import executable
    argv = [executable('dsbeam_control', 'recorder'), '--ros-args', '-r', '__ns:=' + NAMESPACE,
            '-p', 'bag_path:=' + json.dumps(bag), '-p', 'split_seconds:=30.0']
    return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def run(context, seconds, rate, bag, kill_at=None):
    """One recording of ``seconds`` of both streams; returns the figures."""
    from dsbeam_control.recording.info import bag_info
    from dsbeam_control.recording.repair import repair
    source = CountingSource(context, rate)
    recorder = _start_recorder(bag)
    try:
        if not source.wait_subscribed():
            raise RuntimeError('the recorder did not subscribe within 60 s')
        cpu0, t0 = cpu_seconds(recorder.pid), time.monotonic()
        source.start()
        killed = False
        while time.monotonic() - t0 < seconds:
            source.spin_for(0.5)
            if kill_at is not None and not killed and time.monotonic() - t0 >= kill_at:
                cpu1 = cpu_seconds(recorder.pid)
                os.killpg(recorder.pid, signal.SIGKILL)
                killed_after, killed = time.monotonic() - t0, True
                sent_at_kill = source.sent
        source.stop()
        wall = time.monotonic() - t0
        source.spin_for(1.0)                    # the last messages on their way
        if not killed:
            cpu1 = cpu_seconds(recorder.pid)
            os.killpg(recorder.pid, signal.SIGINT)
        recorder.wait(timeout=60)
        figures = {'seconds': round(wall, 1), 'published_per_topic': source.sent,
                   'publish_rate_hz': round(source.sent / wall, 1),
                   'recorder_cpu_fraction': round((cpu1 - cpu0) / (
                       killed_after if killed else wall), 4)}
        if killed:
            report = repair(bag)
            figures.update(killed_after_s=round(killed_after, 1), sent_at_kill=sent_at_kill,
                           recovered_files=len(report['recovered_files']))
            reference = sent_at_kill
        else:
            reference = source.sent
        info = bag_info(bag)
        counts = {t: info['topics'].get(NAMESPACE + '/' + t, {}).get('count', 0) for t in TOPICS}
        figures.update({'recorded_' + t: counts[t] for t in TOPICS})
        figures['lost_messages'] = sum(max(0, reference - counts[t]) for t in TOPICS)
        figures['lost_seconds_of_stream'] = round(
            max(reference - counts[t] for t in TOPICS) / max(figures['publish_rate_hz'], 1e-9), 3)
        figures['bag_files'] = len(info['files'])
        figures['bag_mib'] = round(sum(os.path.getsize(os.path.join(bag, f))
                                       for f in info['files']) / 2**20, 2)
        return figures
    finally:
        if recorder.poll() is None:
            os.killpg(recorder.pid, signal.SIGKILL)
            recorder.wait(timeout=10)
        source.node.destroy_node()


def report(lossless, killed):
    """The doc text of one benchmark run."""
    rows = [
        ('streams, achieved rate', '2 x %.1f Hz for %.0f s' % (
            lossless['publish_rate_hz'], lossless['seconds'])),
        ('published per topic / recorded', '%d / %d and %d' % (
            lossless['published_per_topic'], lossless['recorded_joint_states'],
            lossless['recorded_rack_command'])),
        ('messages lost (SIGINT stop)', '%d' % lossless['lost_messages']),
        ('recorder CPU', '%.1f %% of one core' % (100 * lossless['recorder_cpu_fraction'])),
        ('bag', '%d MCAP files, %.1f MiB (zstd)' % (lossless['bag_files'], lossless['bag_mib'])),
        ('SIGKILL after %.0f s, then repair' % killed['killed_after_s'],
         '%d messages lost = %.2f s of the streams' % (
             killed['lost_messages'], killed['lost_seconds_of_stream'])),
    ]
    lines = ['| recording benchmark | figure |', '| --- | --- |']
    lines += ['| %s | %s |' % row for row in rows]
    return '\n'.join(lines) + '\n'


def main(argv=None):
    """Run both recordings and write the results."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], allow_abbrev=False)
    parser.add_argument('--minutes', type=float, default=10.0)
    parser.add_argument('--kill-seconds', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--out', default=RESULTS, help='directory for record.md and record.csv')
    args = parser.parse_args(argv)
    import rclpy
    from dsbeam_control.benchmarking import update_readme_section, write_results
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    try:
        with tempfile.TemporaryDirectory() as scratch:
            lossless = run(context, args.minutes * 60, args.rate, os.path.join(scratch, 'run'))
            killed = run(context, args.kill_seconds, args.rate, os.path.join(scratch, 'killed'),
                         kill_at=0.75 * args.kill_seconds)
    finally:
        context.try_shutdown()
    text = report(lossless, killed)
    print(text)
    print(json.dumps({'lossless': lossless, 'killed': killed}, indent=1))
    fields = list(dict.fromkeys(['run', *lossless, *killed]))
    rows = [{f: row.get(f, '') for f in fields}
            for row in (dict(run='lossless', **lossless), dict(run='killed', **killed))]
    write_results(args.out, 'record', text, rows)
    if os.path.abspath(args.out) == RESULTS:
        update_readme_section('record', text)
    return 0 if lossless['lost_messages'] == 0 else 1


if __name__ == '__main__':
    sys.exit(main())
