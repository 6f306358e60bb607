#!/usr/bin/env python3
"""CPU per arm: sim_node and controller at their default rates, against a baseline commit.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/cpu_benchmark.py [--baseline REF]
[--rounds N] [--seconds S] [--two-arm-moves M] [--quick]``. Writes ``results/cpu.md`` and
``results/cpu.csv`` beside this script and the section between the cpu-benchmark markers of
dsbeam_control/doc/performance.md.

Both versions run side by side in one run: the baseline's two packages (``dsbeam_control``,
``dsbeam_sim_node``; REF, by default the main branch before the CPU work) are taken out of git
into a temporary folder, and both versions' nodes are started the same way (``python -c``
importing the node's ``main`` from that version's sources), with the installed parameter
files, each stack in a namespace of its own.

1. **One arm** (sim_node and controller, drives enabled): CPU of each process and its
   children (the controller's solver process) from /proc, over S s holding and S s moving
   between two goals; N rounds, the versions alternating. Beside it the wake-ups per second
   of each process's threads by kind (voluntary context switches, from /proc): on this
   machine a wake-up costs tens of microseconds of CPU before any work (``wakeup_cost.py``).
2. **Where the time goes**, one run per version under ``cpu_profiler.py``: thread CPU time of
   the named functions (their own time, without the named functions they call), holding and
   moving; executor turns are ``spin_once``'s own time (building and waiting on the wait set,
   dispatch, and rclpy's message conversion of what it takes); "the rest" is the process's CPU
   outside every named function (middleware threads, the loop threads' wake-ups, the
   interpreter). The profiler's own cost is in the figures.
3. **Goal latency**: tip goals (the controller benchmark's targets, twice each) to one arm of
   each version, R rounds alternating: from sending the MoveTo request to its response
   (inverse kinematics and the path check in the controller's worker) and to the first
   command that moves, seen by this process.
4. **Two arms** (``/left`` and ``/right``) moving at once, M moves each: each move's duration
   from the arm's own command stream (the stamp of the first moving command to that of the
   first at the target at rest) against its planned duration, and the longest gap between two
   commands of a stream, in control periods: while the moves ran (first goal to last
   arrival), and over the whole stream (start-up, enabling and discovery too). The stream
   watcher of this process is a reliable reader of both command streams (a lost sample would
   read as a gap of the controller's): their writers acknowledge it, in both versions alike.
"""

import argparse
import bisect
import io
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tarfile
import tempfile
import threading
import time

import numpy as np
from dsbeam_control.benchmarking import (
    GOALS,
    REPO_README,
    probe_summary,
    process_cpu_seconds,
    start_probe,
    update_readme_section,
    write_results,
)
from dsbeam_control.bringup import share

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
REPO = os.path.dirname(REPO_README)
# main before the CPU work (issue 25): the last commit of the session that resolved 22 and 24.
BASELINE = 'a574946'
PERIOD = 1.0 / 250.0          # the default control and servo period [s]
NODES = {'sim_node': ('dsbeam_sim_node', 'dsbeam_sim_node.sim_node'),
         'controller': ('dsbeam_control', 'dsbeam_control.controller.node')}

# What the profiler measures, and the row each function's own time goes to.
ROWS = (
    ('executor turns', ['rclpy.executors:SingleThreadedExecutor.spin_once']),
    ('servo cycle / control cycle (own)', ['dsbeam_sim_node.sim_node:SimNode._step',
                                           'dsbeam_control.controller.node:ControllerNode._cycle']),
    ('stream in: callbacks or polled take', [
        'dsbeam_sim_node.sim_node:SimNode._on_command',
        'dsbeam_control.controller.node:ControllerNode._on_joint_states',
        'dsbeam_control.controller.node:ControllerNode._on_own_topic',
        'dsbeam_control.controller.node:ControllerNode._on_drive_status',
        'dsbeam_control.polled:PolledSubscription.take',
        'dsbeam_control.stream_codec:Decoder.__call__']),
    ('rack command check and drive guard', ['dsbeam_sim_node.sim_node:SimNode._apply_command']),
    ('servo model', ['dsbeam_sim_node.servo:ServoBank.step',
                     'dsbeam_sim_node.servo:ServoBank.measured']),
    ('controller core step (Ruckig, rack map)', [
        'dsbeam_control.controller.core:ControllerCore.step']),
    ('publishing (conversion and middleware write)', [
        'rclpy.publisher:Publisher.publish', 'dsbeam_control.stream_codec:Encoder.encode']),
    ('arm state (estimate or model)', [
        'dsbeam_sim_node.sim_node:SimNode._publish_state',
        'dsbeam_control.controller.node:ControllerNode._publish_state']),
    ('visuals (backbone, markers)', ['dsbeam_sim_node.sim_node:SimNode._publish_visuals']),
    ('drive status, diagnostics', [
        'dsbeam_sim_node.sim_node:SimNode._publish_status',
        'dsbeam_control.controller.node:ControllerNode._publish_diagnostics']),
)
TARGETS = [name for _, names in ROWS for name in names]


def extract(ref, into):
    """The two packages' sources at git ``ref`` under ``into``; their import paths."""
    archive = subprocess.run(
        ['git', '-C', REPO, 'archive', '--format=tar', ref, 'dsbeam_control/dsbeam_control',
         'dsbeam_sim_node/dsbeam_sim_node'], capture_output=True, check=False)
    if archive.returncode != 0:
        raise SystemExit('cpu_benchmark: cannot take %s out of git: %s'
                         % (ref, archive.stderr.decode().strip()))
    with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
        tar.extractall(into, filter='data')
    return [os.path.join(into, 'dsbeam_control'), os.path.join(into, 'dsbeam_sim_node')]


def tree_paths():
    """The import paths of this tree's two packages."""
    return [os.path.join(REPO, 'dsbeam_control'), os.path.join(REPO, 'dsbeam_sim_node')]


def baseline_and_tree(ref, work):
    """{'baseline': import paths of ``ref`` extracted under ``work``, 'this tree': this tree's}."""
    return {'baseline': extract(ref, os.path.join(work, 'baseline')), 'this tree': tree_paths()}


class Arm:
    """sim_node and controller of one version in ``namespace``, optionally profiled.

    ``preload(name)``, when given, returns Python code each node's process runs before its
    ``main`` (the modules beside this script import).
    """

    def __init__(self, paths, namespace, profile_dir=None, preload=None):
        self.namespace, self.procs, self.outputs = namespace, {}, {}
        for name, (package, module) in NODES.items():
            code = 'import sys; sys.path[:0] = %r; ' % (paths + [HERE])
            if profile_dir:
                out = os.path.join(profile_dir, '%s%s.jsonl' % (namespace.strip('/'), name))
                self.outputs[name] = out
                code += 'import cpu_profiler; cpu_profiler.install(%r, %r); ' % (TARGETS, out)
            if preload:
                code += preload(name) + '; '
            code += 'from %s import main; main()' % module
            argv = [sys.executable, '-c', code, '--ros-args', '-r', '__ns:=' + namespace,
                    '--params-file', share(package, 'config', name + '.yaml')]
            self.procs[name] = subprocess.Popen(argv, stdout=subprocess.DEVNULL,
                                                stderr=subprocess.DEVNULL,
                                                start_new_session=True)

    def cpu(self):
        """CPU seconds so far of each node's process and its children."""
        return {name: tree_cpu_seconds(proc.pid) for name, proc in self.procs.items()}

    def wakeups(self):
        """:func:`tree_wakeups` of each node's process."""
        return {name: tree_wakeups(proc.pid) for name, proc in self.procs.items()}

    def dump_profiles(self, timeout=10.0):
        """Ask both profiled nodes for their totals; the newest line of each."""
        counts = {n: _lines(out) for n, out in self.outputs.items()}
        for name in self.outputs:
            os.kill(self.procs[name].pid, signal.SIGUSR1)
        end = time.monotonic() + timeout
        while time.monotonic() < end and any(
                _lines(out) <= counts[n] for n, out in self.outputs.items()):
            time.sleep(0.05)
        return {n: json.loads(open(out).read().splitlines()[-1])
                for n, out in self.outputs.items()}

    def stop(self):
        """Stop both nodes by their ids: SIGINT, then SIGKILL after 10 s."""
        for proc in self.procs.values():
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5.0)


def _lines(path):
    return len(open(path).read().splitlines()) if os.path.exists(path) else 0


def _children(pid):
    """The ids of the processes whose parent is ``pid`` (from /proc)."""
    found = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open('/proc/%s/stat' % entry) as stream:
                if int(stream.read().rsplit(')', 1)[1].split()[1]) == pid:
                    found.append(int(entry))
        except (OSError, ValueError, IndexError):
            continue          # ended meanwhile
    return found


def tree_cpu_seconds(pid):
    """CPU seconds of process ``pid`` and of its children (from /proc)."""
    total = process_cpu_seconds(pid)
    for child in _children(pid):
        try:
            total += process_cpu_seconds(child)
        except (OSError, ValueError, IndexError):
            continue          # ended meanwhile
    return total


# The threads of a node's process by what wakes them (Fast DDS names its threads `dds.*`;
# Python's threads keep the process's name): the middleware's timed events (heartbeats and
# acknowledgements of reliable readers and writers), its other threads (a receive thread per
# transport port, the shared-memory watchdog, the asynchronous writer), and the node's own
# threads (its loops, the periodic tasks, the executor).
WAKE_KINDS = (('middleware events', ('dds.ev',)), ('middleware transport', ('dds.',)),
              ('own threads', ()))


def _wake_kind(comm):
    """The kind of WAKE_KINDS of a thread named ``comm`` (the last kind takes every name)."""
    return next(kind for kind, prefixes in WAKE_KINDS
                if not prefixes or comm.startswith(prefixes))


def tree_wakeups(pid):
    """{thread id: (kind, voluntary context switches so far)} of ``pid`` and its children.

    A voluntary switch is a thread going to sleep (a wait, a lock, a read), so each wake-up
    of it is one; counted from /proc.
    """
    threads = {}
    for proc in [pid] + _children(pid):
        try:
            tids = os.listdir('/proc/%d/task' % proc)
        except OSError:
            continue
        for tid in tids:
            base = '/proc/%d/task/%s/' % (proc, tid)
            try:
                with open(base + 'comm') as stream:
                    comm = stream.read().strip()
                with open(base + 'status') as stream:
                    status = stream.read()
                count = int(status.split('\nvoluntary_ctxt_switches:')[1].split()[0])
            except (OSError, ValueError, IndexError):
                continue      # ended meanwhile
            threads[int(tid)] = (_wake_kind(comm), count)
    return threads


def wakeups_per_second(before, after, elapsed):
    """{kind: wake-ups per second} between two :func:`tree_wakeups` of the same process.

    Only threads alive at both count (a thread started or ended between them has no span).
    """
    rates = {kind: 0.0 for kind, _ in WAKE_KINDS}
    for tid, (kind, count) in after.items():
        if tid in before:
            rates[kind] += (count - before[tid][1]) / elapsed
    return rates


class Client:
    """The benchmark's node: services of the arms, their command streams taken by a thread."""

    def __init__(self):
        from dsbeam_control.cli.ros_commands import RosClient
        self.ros = RosClient('cpu_benchmark')
        self.streams = {}
        self._stop = threading.Event()
        self._thread = None

    def enable(self, namespace, timeout=30.0):
        """Enable the drives of the arm in ``namespace``; exits naming the reason if refused."""
        from dsbeam_msgs.srv import Command
        answer, error = self.ros.call(Command, namespace + '/drive/enable', Command.Request(),
                                      timeout)
        if answer is None or not answer.success:
            raise SystemExit('cpu_benchmark: enabling %s failed: %s'
                             % (namespace, error or answer.message))
        self.ros.spin_until(lambda: False, 1.0)    # the controller sees the drives' status

    def move(self, namespace, goal):
        """Send a configuration goal; (planned duration [s], rack target) or None."""
        from dsbeam_msgs.srv import MoveTo
        request = MoveTo.Request()
        request.goal.type = 0
        request.goal.configuration.length = float(goal[0])
        request.goal.configuration.a = [float(v) for v in goal[1:3]]
        request.goal.configuration.b = [float(v) for v in goal[3:5]]
        request.goal.speed_scaling = 1.0
        answer, _ = self.ros.call(MoveTo, namespace + '/controller/move_to', request, 15.0)
        if answer is None or not answer.success:
            return None
        return answer.planned_duration, np.array(answer.rack_target)

    def watch(self, namespaces):
        """Take each arm's rack_command stream from a thread: (stamp [s], q, v) records."""
        from dsbeam_control.polled import PolledSubscription
        from dsbeam_control.stream_codec import Decoder

        from dsbeam_msgs.msg import RackCommand
        polled = {ns: PolledSubscription(self.ros.node, RackCommand, ns + '/rack_command',
                                         1000, raw=True) for ns in namespaces}
        decoders = {ns: Decoder() for ns in namespaces}
        self.streams = {ns: [] for ns in namespaces}

        def keep(ns):
            def on_message(raw, info):
                msg = decoders[ns](raw)
                self.streams[ns].append((msg.stamp, msg.first.copy(), msg.second.copy()))
            return on_message

        def run():
            while not self._stop.wait(0.05):
                for ns, sub in polled.items():
                    sub.take(keep(ns))
        self._thread = threading.Thread(target=run, name='stream_watch', daemon=True)
        self._thread.start()

    def close(self):
        """Stop the stream thread, destroy the node."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.ros.close()


def start_arm(client, paths, namespace, profile_dir=None):
    """An :class:`Arm` started with its drives enabled."""
    arm = Arm(paths, namespace, profile_dir)
    client.enable(namespace)
    return arm


def keep_moving(client, namespace, seconds):
    """Move between the two goals, each followed to its planned end, for ``seconds``."""
    end, k = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        planned = client.move(namespace, GOALS[k % 2])
        k += 1
        wait = planned[0] + 0.1 if planned else 0.5
        client.ros.spin_until(lambda: time.monotonic() >= end,
                              max(0.0, min(wait, end - time.monotonic())))
    return k


def one_arm(client, paths, namespace, seconds, profile_dir=None):
    """CPU fractions (holding, moving) of sim_node and controller; profiles when asked."""
    arm = start_arm(client, paths, namespace, profile_dir)
    try:
        client.ros.spin_until(lambda: False, 2.0)
        out = {}
        profiles = [arm.dump_profiles()] if profile_dir else []
        for phase in ('holding', 'moving'):
            wakes, before, t0 = arm.wakeups(), arm.cpu(), time.monotonic()
            if phase == 'holding':
                client.ros.spin_until(lambda: False, seconds)
            else:
                keep_moving(client, namespace, seconds)
            after, elapsed = arm.cpu(), time.monotonic() - t0
            wakes_after = arm.wakeups()
            for name in NODES:
                out['%s_%s' % (phase, name)] = (after[name] - before[name]) / elapsed
                for kind, rate in wakeups_per_second(wakes[name], wakes_after[name],
                                                     elapsed).items():
                    out['%s_%s_wakeups_%s' % (phase, name, kind.replace(' ', '_'))] = rate
            if profile_dir:
                profiles.append(arm.dump_profiles())
        return out, profiles
    finally:
        arm.stop()


def goal_latency(client, paths, namespace, repeats=2):
    """Tip goals to a fresh arm: the latencies and the tip's lag.

    Returns [(request to response, request to first moving command)] [s] and the largest
    distance while moving of the simulated tip from the commanded one at the same time [m]
    (the controller benchmark's dynamic tip error).
    """
    from controller_benchmark import TARGETS, dynamic_tip_error

    from dsbeam_msgs.msg import ArmState, RackCommand
    from dsbeam_msgs.srv import MoveTo
    seen, commands, truth = [], [], []   # (arrival [s], positions); (stamp [s], ...) both

    def on_command(msg):
        seen.append((time.monotonic(), np.array(msg.position)))
        commands.append((_stamp(msg), seen[-1][1]))

    def on_truth(msg):
        p = msg.tip_pose.position
        truth.append((_stamp(msg), np.array([p.x, p.y, p.z])))
    subscriptions = [client.ros.node.create_subscription(
        RackCommand, namespace + '/rack_command', on_command, 1000),
        client.ros.node.create_subscription(ArmState, namespace + '/sim_node/arm_state',
                                            on_truth, 100)]
    arm = start_arm(client, paths, namespace)
    out = []
    try:
        client.ros.spin_until(lambda: False, 2.0)
        # Discovery first, so that the latency is the controller's, not DDS matching.
        client.ros.call(MoveTo, namespace + '/controller/move_to', MoveTo.Request(), 15.0)
        for position, direction in TARGETS * repeats:
            request = MoveTo.Request()
            request.goal.type = 1
            tip = request.goal.tip_target
            tip.position.x, tip.position.y, tip.position.z = (float(v) for v in position)
            tip.direction.x, tip.direction.y, tip.direction.z = (float(v) for v in direction)
            held, sent = len(seen), time.monotonic()
            answer, _ = client.ros.call(MoveTo, namespace + '/controller/move_to', request, 15.0)
            answered = time.monotonic()
            if answer is None or not answer.success or not held:
                out.append((float('nan'), float('nan')))
                continue

            def first_move(start=held):
                return next((seen[k][0] for k in range(start, len(seen))
                             if np.any(seen[k][1] != seen[start - 1][1])), None)
            client.ros.spin_until(lambda: first_move() is not None, 2.0)
            out.append((answered - sent, (first_move() or float('nan')) - sent))
            client.ros.spin_until(lambda: False, answer.planned_duration + 0.4)
    finally:
        arm.stop()
        for subscription in subscriptions:
            client.ros.node.destroy_subscription(subscription)
    return out, dynamic_tip_error(commands, truth)


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def latency_phase(client, versions, rounds, rows):
    """Goal latencies of each version, the rounds alternating; appended to ``rows`` too."""
    latency = {v: ([], []) for v in versions}      # (latencies, tip errors of the rounds)
    for k in range(rounds):
        for v, paths in versions.items():
            print('goal latency, %s, round %d/%d' % (v, k + 1, rounds), flush=True)
            values, tip_error = goal_latency(client, paths, '/lat_%s_%d' % (v[0], k))
            latency[v][0].extend(values)
            latency[v][1].append(tip_error)
            rows.append({'part': 'tip error while moving', 'version': v, 'round': k + 1,
                         'max_tip_error_m': tip_error})
    for v, (values, _) in latency.items():
        for answered, moved in values:
            rows.append({'part': 'goal latency', 'version': v, 'response_s': answered,
                         'first_moving_command_s': moved})
    return latency


def profile_table(profiles):
    """Rows (phase, process, row label) -> core fraction, from the three dumps of one run."""
    table = {}
    for phase, (a, b) in (('holding', profiles[0:2]), ('moving', profiles[1:3])):
        for name in NODES:
            first, second = a[name], b[name]
            elapsed = second['monotonic_s'] - first['monotonic_s']
            total = (second['process_cpu_s'] - first['process_cpu_s']) / elapsed
            named = 0.0
            for label, targets in ROWS:
                own = sum(second['functions'].get(t, [0, 0, 0])[1]
                          - first['functions'].get(t, [0, 0, 0])[1] for t in targets) / elapsed
                if any(t in second['functions'] for t in targets):
                    table[(phase, name, label)] = own
                named += own
            table[(phase, name, 'the rest (middleware threads, wake-ups, interpreter)')] = (
                total - named)
            table[(phase, name, 'process total')] = total
    return table


def arrival(records, start_after, target, limit):
    """(start stamp, end stamp) of the move in ``records`` after ``start_after`` [s], or None."""
    start = None
    first = bisect.bisect_left(records, start_after, key=lambda r: r[0])
    for stamp, q, v in records[first:]:
        if start is None:
            if np.any(v != 0.0):
                start = stamp
            continue
        if np.abs(q - target).max() <= 1e-6 and not np.any(np.abs(v) > 1e-9):
            return start, stamp
        if stamp > start + limit:
            return None
    return None


def two_arms(client, paths, moves, tag):
    """Both arms moving at once, ``moves`` goals each; per-move ratios and stream gaps."""
    namespaces = ('/left_' + tag, '/right_' + tag)
    client.watch(namespaces)
    arms = [start_arm(client, paths, ns) for ns in namespaces]
    ratios = {ns: [] for ns in namespaces}
    floor = None
    try:
        client.ros.spin_until(lambda: False, 2.0)
        # The floor beside them: a thread that only wakes at 250 Hz under SCHED_FIFO 50, in a
        # process of its own, no ROS: the longest period this machine gives any loop meanwhile.
        floor = start_probe('floor', '250', str(2.5 * moves), '50')
        before, t0 = [a.cpu() for a in arms], time.monotonic()
        first_sent = time.time()
        for k in range(moves):
            sent = time.time()
            plans = {ns: client.move(ns, GOALS[k % 2]) for ns in namespaces}
            longest = max((p[0] for p in plans.values() if p), default=1.0)
            wall_limit = 3.0 * longest + 2.0

            # Judged only once the moves should be over (a scan of the streams costs CPU the
            # arms would miss), then every 0.1 s until the limit.
            client.ros.spin_until(lambda: False, longest + 0.1)
            done = {}
            while len(done) < len(plans) and time.time() < sent + wall_limit:
                for ns, plan in plans.items():
                    found = plan and arrival(client.streams[ns], sent, plan[1], wall_limit)
                    if found:
                        done[ns] = found
                    elif plan is None:
                        done[ns] = None
                client.ros.spin_until(lambda: False, 0.1)
            for ns, plan in plans.items():
                found = done.get(ns)
                ratios[ns].append((found[1] - found[0]) / plan[0] if found else float('inf'))
            print('  %s move %d/%d: %s' % (tag, k + 1, moves, ', '.join(
                '%.3f' % ratios[ns][-1] for ns in namespaces)), flush=True)
        elapsed, last_seen = time.monotonic() - t0, time.time()
        cpu = sum(sum(a.cpu().values()) - sum(b.values()) for a, b in zip(arms, before,
                                                                           strict=True))
        floor_max = probe_summary(floor, 2.5 * moves + 60.0)['period_max_ms'] * 1e-3 / PERIOD
    finally:
        for arm in arms:
            arm.stop()
        if floor is not None and floor.poll() is None:
            os.killpg(floor.pid, signal.SIGKILL)
            floor.wait(timeout=5.0)
    gaps = {}
    for ns in namespaces:
        stamps = np.array([r[0] for r in client.streams[ns]])
        # While the moves ran (from the first goal to the last arrival) and over the whole
        # stream (start-up, enabling and discovery included), apart.
        moving = stamps[(stamps >= first_sent) & (stamps <= last_seen)]
        gaps[ns] = tuple(float(np.diff(s).max() / PERIOD) if len(s) > 1 else float('nan')
                         for s in (moving, stamps))
    return ratios, gaps, cpu / elapsed, floor_max


def main(argv=None):
    """Run the benchmark; write its results unless ``--quick``."""
    parser = argparse.ArgumentParser(allow_abbrev=False,
                                     description=__doc__.split('\n\n', 1)[0])
    parser.add_argument('--baseline', default=BASELINE, help='git ref of the code to compare '
                        'against (default %(default)s)')
    parser.add_argument('--rounds', type=int, default=3, help='one-arm rounds per version')
    parser.add_argument('--seconds', type=float, default=10.0, help='seconds per phase')
    parser.add_argument('--two-arm-moves', type=int, default=30, help='moves per arm')
    parser.add_argument('--latency-rounds', type=int, default=2,
                        help='goal-latency rounds per version')
    parser.add_argument('--quick', action='store_true', help='one round, 3 s, 4 moves '
                        '(a check of the script; nothing is written)')
    args = parser.parse_args(argv)
    if args.quick:
        args.rounds, args.seconds, args.two_arm_moves, args.latency_rounds = 1, 3.0, 4, 1
    work = tempfile.mkdtemp(prefix='dsbeam_cpu_')
    client = None
    try:
        versions = baseline_and_tree(args.baseline, work)
        client = Client()
        rows, cpu = [], {v: [] for v in versions}
        for k in range(args.rounds):
            for v, paths in versions.items():
                print('one arm, %s, round %d/%d' % (v, k + 1, args.rounds), flush=True)
                figures, _ = one_arm(client, paths, '/cpu_%s_%d' % (v[0], k), args.seconds)
                cpu[v].append(figures)
                rows.append({'part': 'one arm', 'version': v, 'round': k + 1, **figures})
        profiles = {}
        os.makedirs(os.path.join(work, 'profile'))
        for v, paths in versions.items():
            print('profile, %s' % v, flush=True)
            _, dumps = one_arm(client, paths, '/prof_%s' % v[0], args.seconds,
                               profile_dir=os.path.join(work, 'profile'))
            profiles[v] = profile_table(dumps)
            for (phase, node, label), value in profiles[v].items():
                rows.append({'part': 'profile', 'version': v, 'phase': phase, 'node': node,
                             'row': label, 'core': value})
        latency = latency_phase(client, versions, args.latency_rounds, rows)
        two = {}
        for v, paths in versions.items():
            print('two arms, %s' % v, flush=True)
            two[v] = two_arms(client, paths, args.two_arm_moves, v[0])
            ratios, gaps, load, floor_max = two[v]
            for ns, values in ratios.items():
                rows.append({'part': 'two arms', 'version': v, 'arm': ns,
                             'worst_ratio': max(values), 'median_ratio': statistics.median(
                                 values), 'max_gap_moving_periods': gaps[ns][0],
                             'max_gap_whole_run_periods': gaps[ns][1], 'cpu_cores': load,
                             'floor_max_period_periods': floor_max})
    finally:
        if client is not None:
            client.close()
        shutil.rmtree(work, ignore_errors=True)
    text = report(args, cpu, profiles, latency, two)
    print(text)
    if not args.quick:
        write_results(RESULTS, 'cpu', text, rows)
        update_readme_section('cpu-benchmark', text)
    return 0


def _median(runs, key):
    return statistics.median(r[key] for r in runs)


def _wakeup_lines(base, now):
    """The wake-up table of the report (its lines, a blank one first)."""
    lines = ['', 'Wake-ups per second of each process (voluntary context switches of its '
             'threads, from /proc, medians over the rounds): the middleware\'s timed events '
             '(Fast DDS `dds.ev`: heartbeats and acknowledgements of reliable readers and '
             'writers), its other threads (the receive threads `dds.shm.<port>` and '
             '`dds.udp.<port>`, the shared-memory watchdog, the asynchronous writer) and the '
             'node\'s own '
             'threads (its loops, periodic tasks and executor; a wait for the interpreter '
             'lock counts too):', '',
             '| phase | version | process | %s | total |' % ' | '.join(
                 kind for kind, _ in WAKE_KINDS), '|---|---|---|---|---|---|---|']
    for phase in ('holding', 'moving'):
        for v, runs in (('baseline', base), ('this tree', now)):
            for node in NODES:
                keys = ['%s_%s_wakeups_%s' % (phase, node, kind.replace(' ', '_'))
                        for kind, _ in WAKE_KINDS]
                rates = [_median(runs, key) for key in keys]
                lines.append('| %s | %s | %s | %s | **%.0f** |' % (
                    phase, v, node, ' | '.join('%.0f' % r for r in rates),
                    statistics.median(sum(r[key] for key in keys) for r in runs)))
    return lines


def report(args, cpu, profiles, latency, two):
    """The results as the markdown text of results/cpu.md."""
    import platform
    base, now = cpu['baseline'], cpu['this tree']
    lines = ['CPU per arm (%s, Python %s, %s, %d cores); baseline %s against this tree, side '
             'by side in one run, %d rounds each alternating, %.0f s per phase; fractions of '
             'one core, medians over the rounds.' % (
                 platform.machine(), platform.python_version(), time.strftime('%Y-%m-%d'),
                 os.cpu_count(), args.baseline, args.rounds, args.seconds), '',
             '| phase | version | sim_node | controller | together | ratio to the baseline |',
             '|---|---|---|---|---|---|']
    for phase in ('holding', 'moving'):
        together = {v: statistics.median(r['%s_sim_node' % phase] + r['%s_controller' % phase]
                                         for r in runs) for v, runs in cpu.items()}
        for v, runs in (('baseline', base), ('this tree', now)):
            lines.append('| %s | %s | %.3f | %.3f | **%.3f** | %s |' % (
                phase, v, _median(runs, '%s_sim_node' % phase),
                _median(runs, '%s_controller' % phase), together[v],
                '%.2f' % (together[v] / together['baseline']) if v != 'baseline' else '-'))
    lines += _wakeup_lines(base, now)
    lines += ['', 'Where the time goes (own thread CPU time of each part, in cores; one '
              'profiled run per version, the profiler\'s cost included):', '',
              '| process | part | baseline holding | baseline moving | this tree holding | '
              'this tree moving |', '|---|---|---|---|---|---|']
    labels = [label for label, _ in ROWS] + [
        'the rest (middleware threads, wake-ups, interpreter)', 'process total']
    for node in NODES:
        for label in labels:
            cells = [profiles[v].get((phase, node, label)) for v in ('baseline', 'this tree')
                     for phase in ('holding', 'moving')]
            if all(not c for c in cells):      # not a part of this process
                continue
            lines.append('| %s | %s | %s |' % (node, label, ' | '.join(
                '-' if c is None else '%.3f' % c for c in cells)))
    lines += ['', 'Goal latency, tip goals (the controller benchmark\'s four targets, twice '
              'each, %d rounds per version alternating; the arm moves to each, then the next '
              'is sent), medians and worst, in ms:' % args.latency_rounds, '',
              '| version | goals | request to response | worst | request to the first '
              'moving command | worst | tip error while moving, each round [mm] |',
              '|---|---|---|---|---|---|---|']
    for v, (values, tip_errors) in latency.items():
        figures = np.array(values, dtype=float).reshape(-1, 2) * 1e3
        lines.append('| %s | %d | %.1f | %.1f | %.1f | %.1f | %s |' % (
            v, int(np.isfinite(figures[:, 0]).sum()), np.nanmedian(figures[:, 0]),
            np.nanmax(figures[:, 0]), np.nanmedian(figures[:, 1]), np.nanmax(figures[:, 1]),
            ', '.join('%.2f' % (1e3 * e) for e in tip_errors)))
    lines += ['', 'The tip error while moving: the largest distance of the simulated tip '
              '(sim_node\'s arm state) from the tip of the last command stamped before it, '
              'while the arm moves (the controller benchmark\'s figure: servo lag, transport '
              'and scheduling).']
    lines += ['', 'Two arms in one domain, moving at once, %d moves each (the duration of '
              'each move from its own command stream against its planned duration; the '
              'longest gap between two commands in control periods of 4 ms, while the moves '
              'ran and over the whole stream, start-up included):' % (args.two_arm_moves), '',
              '| version | arm | median duration / planned | worst | moves over 1.1 | '
              'longest command gap, moving [periods] | the same, whole run [periods] | the '
              'floor\'s longest period [periods] | CPU of the four nodes [cores] |',
              '|---|---|---|---|---|---|---|---|---|']
    for v, (ratios, gaps, load, floor_max) in two.items():
        for ns, values in ratios.items():
            lines.append('| %s | %s | %.3f | %.3f | %d | %.1f | %.1f | %.1f | %.2f |' % (
                v, ns.rsplit('_', 1)[0], statistics.median(values), max(values),
                sum(1 for r in values if r > 1.1), *gaps[ns], floor_max, load))
    lines += ['', 'The floor: a thread of its own that only wakes at 250 Hz under SCHED_FIFO 50, '
              'no ROS and no work, in a process beside the arms while they move (what this '
              'machine gives any loop then).']
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
