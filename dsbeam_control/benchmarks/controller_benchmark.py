#!/usr/bin/env python3
"""Controller benchmark: timing of the real nodes over DDS, and the speed/accuracy trades.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/controller_benchmark.py [--quick]``.
Writes ``results/controller.md`` and ``results/controller.csv`` beside this script and the
table into dsbeam_control/doc/controller.md between the controller-benchmark markers.

1. Node timing (controller and sim_node as separate processes): achieved rate and period jitter
   (p50, p99, max, from the controller's /diagnostics), controller busy time per cycle, and the
   latency from a move_to request to the first rack command that moves, at 250, 500 and
   1000 Hz.
2. Core timing (no ROS, same process): Ruckig update, consistency projection and IK per call.
3. Interpolation: the consistency residual of the command stream, ``rack`` (straight line in
   rack space) against ``task`` (projected onto consistent rack sets), over seeded moves.
4. Trades at the simulator's tip (ground truth): the final tip error and the tip error while
   moving (against the tip the commands asked for), against speed scaling, the controller's IK
   tier and the control rate.
"""

import argparse
import os
import platform
import sys
import time
import tracemalloc

import numpy as np
import ruckig
from dsbeam_control.benchmarking import (
    move_back_and_forth,
    probe_summary,
    start_probe,
    update_readme_section,
    write_results,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
PRIORITY = 50     # SCHED_FIFO priority of the loop threads measured
TARGETS = [([0.04, 0.0, 0.22], [0.45, 0.0, 1.0]), ([0.0, -0.06, 0.20], [0.0, -0.7, 1.0]),
           ([-0.05, 0.03, 0.25], [-0.4, 0.2, 1.0]), ([0.02, 0.02, 0.30], [0.1, 0.1, 1.0])]


def core_timing(repeats):
    """Per-call times of Ruckig, the consistency projection and IK in the controller core."""
    from dsbeam_control.controller.core import ControllerCore, Limits
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact, solve_ik
    g = ArmGeometry.default()
    from dsbeam_control.controller.core import DRIVE_HOLDING
    core = ControllerCore(g, 250.0, Limits(0.05, 0.5, 10.0))
    core.on_drive_status(DRIVE_HOLDING, False, 'enabled', 0.0)   # goals need enabled drives
    core.on_feedback(rack_lengths_exact(g, [0.2, 0, 0, 0, 0]), 0.0)
    target = [0.3, 0.0, 5.0, 2.0, 10.0]
    core.move_to_configuration(target)
    # Ruckig on the same motion as the core plans (its own instance: the core's is private).
    otg, inp, out = ruckig.Ruckig(6, core.dt), ruckig.InputParameter(6), ruckig.OutputParameter(6)
    inp.synchronization = ruckig.Synchronization.Phase
    inp.current_position = core.command_position.tolist()
    inp.target_position = rack_lengths_exact(g, target).tolist()
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = (
        [value] * 6 for value in core.planning_limits(1.0))
    times = {'ruckig': [], 'projection': []}
    for _ in range(repeats):
        start = time.perf_counter()
        result = otg.update(inp, out)
        times['ruckig'].append(time.perf_counter() - start)
        out.pass_to_input(inp)
        q = np.array(out.new_position)
        start = time.perf_counter()
        core.project_consistent(q, np.array(out.new_velocity), np.array(out.new_acceleration))
        times['projection'].append(time.perf_counter() - start)
        if result == ruckig.Result.Finished:
            break
    ik = []
    for position, direction in TARGETS:
        for tier in ('planar', 'exact_3d'):
            start = time.perf_counter()
            solve_ik(g, position, direction, tier=tier, seed=core.config)
            ik.append((tier, time.perf_counter() - start))
    return {'ruckig_update_us': 1e6 * np.median(times['ruckig']),
            'projection_us': 1e6 * np.median(times['projection']),
            'ik_planar_ms': 1e3 * np.median([t for n, t in ik if n == 'planar']),
            'ik_exact_3d_ms': 1e3 * np.median([t for n, t in ik if n == 'exact_3d'])}


def cycle_allocations(cycles=2000):
    """Python memory a control cycle allocates, as the node runs it (core step, command bytes).

    A ControllerCore moving back and forth between two goals with ideal feedback, and the
    node's RackCommand encoded from each set-point (stream_codec; the publish itself is rclpy's
    C code; the goals are planned between the measured cycles, as the node plans them off the
    loop). Per
    cycle: the peak of tracemalloc's traced memory above its level at the start of the cycle
    (what the cycle allocates at most at one time, freed again by its end), as the median and
    maximum over the cycles, and the net change of Python's allocated blocks per cycle over
    them all (a retained allocation would show as a positive figure).
    """
    from dsbeam_control.controller.core import DRIVE_ENABLED, ControllerCore, Limits
    from dsbeam_control.kinematics import RACK_NAMES, ArmGeometry, rack_lengths_exact
    from dsbeam_control.stream_codec import Encoder
    g = ArmGeometry.default()
    core = ControllerCore(g, 500.0, Limits(0.05, 0.5, 10.0))
    encoder = Encoder('dsbeam_base', RACK_NAMES)
    goals = ([0.3, 0.0, 5.0, 2.0, 10.0], [0.2, 3.0, -4.0, -10.0, 5.0])
    clock = np.zeros(1)          # the cycle time [s] (an array: no float object per cycle)
    moves = np.zeros(1)

    def plan_if_arrived():
        if core.goal is None:
            moves[0] += 1
            core.move_to_configuration(goals[int(moves[0]) % 2], now=clock[0])

    def cycle():
        clock[0] += core.dt
        now = clock[0]
        command = core.step(now)
        if command is not None:
            q, v, a = command
            core.on_feedback(q, now)              # an ideal drive: at the command at once
            core.on_drive_status(DRIVE_ENABLED, False, 'following', now)
            sec, nanosec = divmod(int(now * 1e9), 1_000_000_000)
            encoder.encode(sec, nanosec, q, v, a)

    core.on_drive_status(DRIVE_ENABLED, False, 'following', 0.0)
    core.on_feedback(rack_lengths_exact(g, [0.2, 0, 0, 0, 0]), 0.0)
    for _ in range(200):                          # warm: caches, the first plans
        plan_if_arrived()
        cycle()
    peaks = np.zeros(cycles)
    tracemalloc.start()
    blocks = sys.getallocatedblocks()
    for k in range(cycles):
        plan_if_arrived()
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        cycle()
        peaks[k] = tracemalloc.get_traced_memory()[1] - base
    net_blocks = (sys.getallocatedblocks() - blocks) / cycles
    tracemalloc.stop()
    return {'alloc_peak_median_bytes': float(np.median(peaks)),
            'alloc_peak_max_bytes': float(np.max(peaks)), 'net_blocks_per_cycle': net_blocks,
            'moves': int(moves[0]), 'cycles': cycles}


def consistency(strategy, moves, seed=5):
    """Max |consistency residual| of the command stream over seeded moves [m]."""
    from dsbeam_control.controller.core import DRIVE_ENABLED, ControllerCore, Limits, Mode
    from dsbeam_control.kinematics import ArmGeometry, configuration_from_racks, rack_lengths_exact
    g = ArmGeometry.default()
    rng = np.random.default_rng(seed)
    worst = 0.0
    core = ControllerCore(g, 250.0, Limits(0.05, 0.5, 10.0), strategy=strategy)
    core.on_feedback(rack_lengths_exact(g, [0.2, 0, 0, 0, 0]), 0.0)
    now = 0.0
    moved = 0
    for _ in range(moves):
        goal = [rng.uniform(0.1, 0.33), *rng.uniform(-12, 12, 2), *rng.uniform(-20, 20, 2)]
        core.on_drive_status(DRIVE_ENABLED, False, 'following', now)   # an ideal drive
        if not core.move_to_configuration(goal, now=now).success:
            continue
        moved += 1
        guess = core.config
        while core.mode == Mode.MOVING:
            now += core.dt
            core.on_drive_status(DRIVE_ENABLED, False, 'following', now)
            core.on_feedback(core.command_position, now)     # an ideal drive
            q, _, _ = core.step(now)
            est = configuration_from_racks(g, q, initial=guess, validate=False, tol=1e-12)
            guess = est.x
            worst = max(worst, abs(est.residual))
    if not moved:
        raise RuntimeError('consistency: every seeded move was refused')
    return worst


def node_run(rate, targets, speed=1.0, ik_tier='exact_3d', sim_scene=None):
    """Bring up sim + controller at ``rate``; visit targets; return timing and tip errors."""
    from diagnostic_msgs.msg import DiagnosticArray
    from dsbeam_control.bringup import Stack
    from dsbeam_control.cli.ros_commands import RosClient

    from dsbeam_msgs.msg import ArmState, RackCommand
    from dsbeam_msgs.srv import Command, MoveTo
    stack = Stack(sim=True, scene=sim_scene, quiet=True,
                  params=['rate:=%.1f' % rate, 'ik_tier:=%s' % ik_tier])
    client = RosClient('controller_benchmark')
    stamps, commands, truth = [], [], []

    def stamp(msg):
        return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9

    def on_command(msg):
        stamps.append(time.monotonic())
        commands.append((stamp(msg), np.array(msg.position)))

    def on_truth(msg):
        p = msg.tip_pose.position
        truth.append((stamp(msg), np.array([p.x, p.y, p.z])))
    client.node.create_subscription(RackCommand, 'rack_command', on_command, 1000)
    client.node.create_subscription(ArmState, 'sim_node/arm_state', on_truth, 100)
    errors, latencies = [], []
    try:
        response, error = client.call(Command, 'drive/enable', Command.Request(), 30.0)
        if response is None:
            raise RuntimeError(error)
        if not client.spin_until(lambda: truth, 30.0) or not stack.alive():
            raise RuntimeError('no arm state from sim_node (children alive: %s)'
                               % stack.alive())
        # Discovery first, so that the latency below is the controller's, not DDS matching.
        client.call(MoveTo, 'controller/move_to', MoveTo.Request(), 15.0)
        for position, direction in targets:
            request = MoveTo.Request()
            request.goal.type = 1
            t = request.goal.tip_target
            t.position.x, t.position.y, t.position.z = (float(v) for v in position)
            t.direction.x, t.direction.y, t.direction.z = (float(v) for v in direction)
            request.goal.speed_scaling = float(speed)
            held = len(commands)             # the arm holds: every command so far is the same
            sent = time.monotonic()
            response, error = client.call(MoveTo, 'controller/move_to', request, 15.0)
            if response is None or not response.success:
                errors.append(float('nan'))
                continue
            # Latency: from sending the request to the first command that moves (inverse
            # kinematics and the path check run in the controller's worker meanwhile).
            def moved(start=held):
                return next((stamps[k] for k in range(start, len(commands)) if np.any(
                    commands[k][1] != commands[start - 1][1])), None)
            client.spin_until(lambda: moved() is not None, 2.0)
            latencies.append((moved() or float('nan')) - sent)
            client.spin_until(lambda: False, response.planned_duration + 0.5)
            msg = client.latest(ArmState, 'sim_node/arm_state', 5.0)
            p = msg.tip_pose.position
            errors.append(float(np.linalg.norm(np.array([p.x, p.y, p.z]) - position)))
        dynamic = dynamic_tip_error(commands, truth)
        diag = client.latest(DiagnosticArray, 'diagnostics', 3.0)
        values = {v.key: v.value for v in diag.status[0].values} if diag else {}
    finally:
        client.close()
        stack.stop()
    return {'rate': rate, 'achieved_rate_hz': float(values.get('achieved_rate_hz', 'nan')),
            'period_p50_ms': 1e3 * float(values.get('period_p50_s', 'nan')),
            'period_p99_ms': 1e3 * float(values.get('period_p99_s', 'nan')),
            'period_max_ms': 1e3 * float(values.get('period_max_s', 'nan')),
            'busy_ms': 1e3 * float(values.get('busy_mean_s', 'nan')),
            'latency_ms': 1e3 * float(np.median(latencies)) if latencies else float('nan'),
            'max_tip_error_m': float(np.nanmax(errors)) if errors else float('nan'),
            'max_tracking_tip_error_m': dynamic}


def publisher_run(rate, seconds, loop='timer', priority=0):
    """Arrivals of a bare publisher (the ceiling) next to a running sim_node, and its periods.

    ``loop_probe.py publish`` with ``loop`` and ``priority``, counted by a separate process
    over ``seconds``. Returns the counter's summary with the publisher's own period figures
    (``own_period_p99_ms``, ``own_period_max_ms``, ``own_periods_over_5ms``) added.
    """
    from dsbeam_control.bringup import Stack
    stack = Stack(sim=True, quiet=True, controller=False)
    try:
        counter = start_probe('count', 'rack_command', str(seconds))
        publisher = start_probe('publish', str(rate), str(seconds + 30.0), loop, str(priority))
        arrivals = probe_summary(counter, seconds + 90.0)
        own = probe_summary(publisher, 60.0)
    finally:
        stack.stop()
    return {**arrivals, **{'own_' + k: v for k, v in own.items()}}


def controller_run(rate, seconds, loop='timer', priority=0):
    """Arrivals of the controller's commands next to sim_node, moving between two goals.

    The controller at ``rate`` with ``loop`` and ``loop_priority``, the drives enabled, counted
    by a separate process over ``seconds``. Returns the counter's summary with the controller's
    own diagnostics added (cycle periods, busy time).
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from dsbeam_control.bringup import Stack
    from dsbeam_control.cli.ros_commands import RosClient

    from dsbeam_msgs.srv import Command, MoveTo
    stack = Stack(sim=True, quiet=True, params=['rate:=%.1f' % rate, 'loop:=%s' % loop,
                                                 'loop_priority:=%d' % priority])
    client = RosClient('loop_ceiling')
    try:
        response, error = client.call(Command, 'drive/enable', Command.Request(), 30.0)
        if response is None:
            raise RuntimeError(error)
        counter = start_probe('count', 'rack_command', str(seconds))
        k = move_back_and_forth(client, MoveTo, lambda: counter.poll() is not None)
        controller = probe_summary(counter, 10.0)
        diag = client.latest(DiagnosticArray, 'diagnostics', 3.0)
        values = {v.key: v.value for v in diag.status[0].values} if diag else {}
        controller.update({
            'goals': k, 'own_rate_hz': float(values.get('achieved_rate_hz', 'nan')),
            'own_period_p99_ms': 1e3 * float(values.get('period_p99_s', 'nan')),
            'own_period_max_ms': 1e3 * float(values.get('period_max_s', 'nan')),
            'own_periods_over_5ms': int(float(values.get('stalls', -1))),
            'late_p99_ms': 1e3 * float(values.get('late_p99_s', 'nan')),
            'lock_wait_p99_ms': 1e3 * float(values.get('lock_wait_p99_s', 'nan')),
            'busy_ms': 1e3 * float(values.get('busy_mean_s', 'nan'))})
    finally:
        client.close()
        stack.stop()
    return controller


def loop_floor(rate, seconds, priority):
    """The periods of a thread that only wakes at absolute deadlines (loop_probe.py floor)."""
    own = probe_summary(start_probe('floor', str(rate), str(seconds), str(priority)),
                        seconds + 30.0)
    return {'own_' + k: v for k, v in own.items()}


def _ceiling_row(rate, name, r, ratio):
    """One row of the ceiling table (a figure a run does not have is '-')."""
    def figure(fmt, *keys, scale=1.0):
        values = [r.get(k) for k in keys]
        if any(v is None or v != v for v in values):
            return '-'
        return fmt % tuple(v * scale for v in values)
    return '| %d | %s | %s | %s | %s | %s | %s | %s | %s | %s |' % (
        rate, name, figure('%.0f', 'rate_hz'), '**%.3f**' % ratio if ratio == ratio else '-',
        figure('%.3g / %.3g', 'interval_p99_ms', 'interval_max_ms'),
        figure('%d', 'gaps_over_5ms'),
        figure('%.2f', 'own_period_p99_ms', scale=rate / 1e3) + ' / '
        + figure('%.3g', 'own_period_max_ms'), figure('%d', 'own_periods_over_5ms'),
        figure('%.3g', 'busy_ms'), figure('%.3g / %.3g', 'late_p99_ms', 'lock_wait_p99_ms'))


def dynamic_tip_error(commands, truth):
    """Max distance, while moving, of the simulated tip from the commanded tip at the same time.

    Both streams carry header stamps of the same clock; each ground-truth sample is compared
    with the last command stamped before it, mapped through the exact model. What this measures
    is the tip's lag behind the command: servo lag plus transport and scheduling latency.
    """
    from dsbeam_control.kinematics import ArmGeometry, configuration_from_racks, make_tier
    g = ArmGeometry.default()
    tier = make_tier('exact_3d')
    times = np.array([t for t, _ in commands])
    worst, guess = 0.0, None
    for t, tip in truth:
        k = int(np.searchsorted(times, t)) - 1
        if k < 1 or np.allclose(commands[k][1], commands[k - 1][1], atol=1e-12):
            continue   # before the first command, or holding
        est = configuration_from_racks(g, commands[k][1], initial=guess, validate=False,
                                       tol=1e-10)
        guess = est.x
        worst = max(worst, float(np.linalg.norm(tier.tip_pose(g, est.x)[0] - tip)))
    return worst


def main(argv=None):
    """Run the benchmark, print and save the tables."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--ceiling-only', action='store_true',
                        help='only the ceiling comparison (results/controller_ceiling.*)')
    args = parser.parse_args(argv)
    targets = TARGETS[:2] if args.quick else TARGETS
    lines = ['Controller benchmark (%s, Python %s, %s); controller and sim_node as separate '
             'processes on one 2-core machine' % (platform.machine(), platform.python_version(),
                                                  time.strftime('%Y-%m-%d')), '']
    rows = []
    lines += ['| configured rate [Hz] | achieved [Hz] | period p50 [ms] | p99 [ms] | max [ms] '
              '| busy per cycle [ms] | goal to first moving command [ms] | max tip error [m] |',
              '|---|---|---|---|---|---|---|---|']
    for rate in () if args.ceiling_only else (250.0, 500.0, 1000.0):
        r = node_run(rate, targets)
        rows.append(r)
        lines.append('| %d | %.0f | %.3g | %.3g | %.3g | %.3g | %.3g | %.1e |' % (
            rate, r['achieved_rate_hz'], r['period_p50_ms'], r['period_p99_ms'],
            r['period_max_ms'], r['busy_ms'], r['latency_ms'], r['max_tip_error_m']))
        print(lines[-1], file=sys.stderr)
    window = 10.0 if args.quick else 60.0
    section = len(lines)
    lines += ['', 'The control loop against its ceiling, one after the other in this run, each '
              'next to a running sim_node and counted by a separate process over %g s: the ceiling '
              'is a bare rclpy node that only publishes a RackCommand from a timer; the controller '
              'moves between two goals all along, its cycle run by an rclpy timer, by a thread '
              'of its own woken at absolute deadlines (loop:=thread), and by that thread under '
              'SCHED_FIFO (loop_priority:=%d). The floor is a thread that only wakes at absolute '
              'deadlines, no ROS and no work (SCHED_FIFO %d): what this machine\'s scheduler '
              'gives any loop. Own periods are each process\'s own cycle periods; late is how '
              'long after its deadline the loop thread ran, lock wait how long it then waited '
              'for the callbacks to release the core.' % (window, PRIORITY, PRIORITY), '',
              '| rate [Hz] | loop | delivered [Hz] | ratio to the ceiling | arrival interval p99 '
              '/ max [ms] | arrivals over 5 ms apart | own period p99 [periods] / max [ms] | own '
              'periods over 5 ms | busy per cycle [ms] | late / lock wait p99 [ms] |',
              '|---|---|---|---|---|---|---|---|---|---|']
    ceilings = []
    for rate in (500.0, 1000.0):
        runs = [('floor (no ROS)', loop_floor(rate, window, PRIORITY)),
                ('ceiling: bare timer publisher', publisher_run(rate, window)),
                ('bare publisher, FIFO thread', publisher_run(rate, window, 'thread',
                                                              PRIORITY)),
                ('controller, timer', controller_run(rate, window)),
                ('controller, thread', controller_run(rate, window, 'thread')),
                ('controller, FIFO thread', controller_run(rate, window, 'thread', PRIORITY))]
        ceiling = runs[1][1]['rate_hz']
        for name, r in runs:
            ratio = r['rate_hz'] / ceiling if 'rate_hz' in r and ceiling else float('nan')
            ceilings.append({'rate': rate, 'loop': name, 'ratio': ratio, **r})
            lines.append(_ceiling_row(rate, name, r, ratio))
            print(lines[-1], file=sys.stderr)
    write_results(RESULTS, 'controller_ceiling', '\n'.join(lines[section + 1:]) + '\n',
                  ceilings)
    if args.ceiling_only:
        print('\n'.join(lines[section:]))
        return 0
    core = core_timing(200 if args.quick else 2000)
    lines += ['', 'Core, per call (medians): Ruckig update %.3g us; consistency projection %.3g us;'
              ' IK of the benchmark targets from the current configuration (a cold start, not '
              'a seed near the solution): planar tier %.3g ms, exact_3d tier %.3g ms.' % (
                  core['ruckig_update_us'], core['projection_us'], core['ik_planar_ms'],
                  core['ik_exact_3d_ms'])]
    alloc = cycle_allocations(500 if args.quick else 5000)
    lines += ['', 'Allocations per control cycle (the core step and the command message, in '
              'one process, %d moves between two goals over %d cycles): at most %.0f bytes at a '
              'time (median over the cycles; %.0f bytes in the worst), freed within the cycle; '
              'net Python blocks retained per cycle %.3g.' % (
                  alloc['moves'], alloc['cycles'], alloc['alloc_peak_median_bytes'],
                  alloc['alloc_peak_max_bytes'], alloc['net_blocks_per_cycle'])]
    moves = 3 if args.quick else 12
    from dsbeam_control.kinematics import ArmGeometry
    step = ArmGeometry.default().encoder_step
    res_rack, res_task = consistency('rack', moves), consistency('task', moves)
    lines += ['', 'Consistency residual of the command stream over %d seeded moves (one encoder '
              'count = %.3g um): rack (straight line) %.3g um = %.2g counts; task (projected) '
              '%.3g um = %.2g counts.' % (moves, step * 1e6, res_rack * 1e6, res_rack / step,
                                         res_task * 1e6, res_task / step)]
    lines += ['', 'Trades at the simulator tip (ground truth):', '',
              '| knob | value | max final tip error [m] | max tip error while moving [m] |',
              '|---|---|---|---|']
    trades = []
    for speed in ((0.25, 1.0) if args.quick else (0.1, 0.25, 0.5, 1.0)):
        r = node_run(250.0, targets, speed=speed)
        trades.append(dict(knob='speed scaling', value=speed, **r))
        lines.append('| speed scaling | %g | %.1e | %.1e |' % (speed, r['max_tip_error_m'],
                                                            r['max_tracking_tip_error_m']))
    for tier in ('first_order', 'planar', 'exact_3d'):
        r = node_run(250.0, targets, ik_tier=tier)
        trades.append(dict(knob='controller IK tier', value=tier, **r))
        lines.append('| controller IK tier | %s | %.1e | %.1e |' % (
            tier, r['max_tip_error_m'], r['max_tracking_tip_error_m']))
    for row in rows:
        lines.append('| control rate [Hz] | %d | %.1e | %.1e |' % (
            row['rate'], row['max_tip_error_m'], row['max_tracking_tip_error_m']))
    text = '\n'.join(lines) + '\n'
    write_results(RESULTS, 'controller', text, rows)
    write_results(RESULTS, 'controller_trades', text, trades)   # for trade_figure.py
    print(text)
    if not args.quick:
        update_readme_section('controller-benchmark', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
