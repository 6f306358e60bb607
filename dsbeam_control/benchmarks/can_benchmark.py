#!/usr/bin/env python3
"""CAN driver benchmark: achieved cycle rate against the bus limit, latency, CPU per cycle.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/can_benchmark.py [--quick]``. Writes
``results/can.md`` and ``results/can.csv`` beside this script and the table into
``dsbeam_control/doc/can_driver.md`` between the can-benchmark markers (full runs only).

The driver's own code (CanMaster and CanDrive, as can_driver runs them) against six emulated
CiA 402 drives on python-can's ``virtual`` bus, in one process as with ``emulate:=true``:

- **closed loop**: each cycle sends the next SYNC as soon as all six TPDOs of the previous one
  are in: the highest rate this software reaches, against the bus's theoretical limit for the
  PDO mapping (worst-case stuffing, 1 Mbit/s, heartbeats and status included) as a ratio. A
  virtual bus has no bit timing, so a ratio above 1 means the software is not the bottleneck.
- **paced** at 100, 250 and 300 Hz (absolute deadlines, like a timer): achieved rate, the bus
  load the master counted, SYNC-to-feedback latency (SYNC sent to the sixth TPDO in), the time
  from a new command to the first feedback that moves with it, and CPU per cycle (the cycle
  thread alone, and the whole process with the receive and emulation threads).
- **end to end**: the controller node streaming to the can_driver node at the 50 % bus ceiling,
  with the six emulated drives as a device of their own (``can_drives`` on a loopback
  udp_multicast bus, as ``bringup --can --emulate`` starts them), all as processes: the
  driver's achieved cycle rate as a ratio of the ceiling, counted by a separate process over
  DDS, and the CPU of each process.
"""

import argparse
import math
import os
import platform
import sys
import time

import can
import numpy as np
from dsbeam_control.benchmarking import (
    move_back_and_forth,
    probe_summary,
    process_cpu_seconds,
    start_probe,
    update_readme_section,
    write_results,
)
from dsbeam_control.can.driver import CanDrive
from dsbeam_control.can.emulator import DriveEmulation
from dsbeam_control.can.master import GIL_SWITCH_INTERVAL, CanMaster, MasterConfig
from dsbeam_control.can.settings import default_limits, driver_budget
from dsbeam_control.can.units import RackScaling
from dsbeam_control.kinematics import RACK_NAMES, ArmGeometry, rack_lengths_exact

HERE = os.path.dirname(os.path.abspath(__file__))
RESULTS = os.path.join(HERE, 'results')
NODE_IDS = (1, 2, 3, 4, 5, 6)
BITRATE = 1_000_000


def make_rig(geometry, rate, channel):
    """Emulated drives, a started master and its CanDrive on a private virtual channel."""
    scaling = RackScaling(geometry.pinion_radius, 1.0, geometry.encoder_counts, [1] * 6, [0] * 6)
    q0 = rack_lengths_exact(geometry, [0.2, 0, 0, 0, 0])
    cpm = scaling.counts_per_metre
    emulation = DriveEmulation(channel, NODE_IDS, scaling.to_counts(q0),
                               max_velocity=int(0.06 * cpm))
    master = CanMaster(lambda: can.Bus(interface='virtual', channel=channel,
                                       receive_own_messages=False),
                       MasterConfig(NODE_IDS, rate, max_velocity=int(0.06 * cpm),
                                    heartbeat_timeout=1.0, feedback_timeout=1.0))
    master.start_up()
    drive = CanDrive(master, geometry, scaling, default_limits(geometry), 1.0)
    return emulation, master, drive, q0


def wait_feedback(master, since, timeout=0.05):
    """Closed loop only: poll (bounded) until every drive's TPDO arrived after ``since``."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if np.all(master.last_feedback >= since):
            return float(master.last_feedback.max())
        time.sleep(0)
    return None


def feedback_after(master, since):
    """Arrival of the last of the six TPDOs answering the SYNC sent at ``since``, or None.

    The receive thread stamps each TPDO as it arrives.
    """
    stamps = master.last_feedback
    return float(stamps.max()) if np.all(stamps >= since) else None


def enable(drive, deadline=2.0):
    """Enable the drives, cycling every 4 ms."""
    op = drive.enable()
    end = time.monotonic() + deadline
    while not op.done and time.monotonic() < end:
        drive.tick(time.monotonic())
        time.sleep(0.004)
    assert op.done and op.result[0], op.result


def closed_loop(geometry, seconds):
    """Cycles per second when each SYNC follows the six answers to the previous one."""
    emulation, master, drive, _ = make_rig(geometry, 250.0, 'bench_closed')
    try:
        enable(drive)
        cycles, start = 0, time.monotonic()
        while time.monotonic() - start < seconds:
            sent = time.monotonic()
            drive.tick(sent)
            if wait_feedback(master, sent) is None:
                break
            cycles += 1
        return cycles / (time.monotonic() - start), drive.state.state.name
    finally:
        master.close()
        emulation.close()


def paced(geometry, rate, seconds):
    """A smooth move streamed at ``rate``: rate, bus load, latency and CPU figures (a dict)."""
    emulation, master, drive, q0 = make_rig(geometry, rate, 'bench_%d' % rate)
    try:
        enable(drive)
        period = 1.0 / rate
        steps = int(seconds * rate)
        goal = rack_lengths_exact(geometry, [0.22, 2.0, 0.0, 1.0, 0.0])
        s = (1 - np.cos(np.linspace(0, np.pi, steps))) / 2
        targets = q0[None] + s[:, None] * (goal - q0)[None]
        latency, thread_cpu, command_cpu, motion_latency = [], [], [], []
        check_cpu = []
        check = drive.validate

        def timed_check(*args):
            # The command check alone, inside the real command path (CPU of this thread).
            c0 = time.thread_time()
            try:
                return check(*args)
            finally:
                check_cpu.append(time.thread_time() - c0)
        drive.validate = timed_check
        bits0, process0 = master.bits_on_bus, time.process_time()
        deadline = start = time.monotonic()
        step_at = None
        for k in range(steps):
            now = time.monotonic()
            if k == steps // 2:
                # A step of 20 counts on rack_p0: how long until the feedback moves with it.
                targets[k:, 0] += 20 * drive.scaling.metres_per_count
                step_at, moved_from = now, int(master.position[0])
            c0 = time.thread_time()
            drive.command(now, RACK_NAMES, targets[k])
            c1 = time.thread_time()
            sent = time.monotonic()
            drive.tick(sent)
            thread_cpu.append(time.thread_time() - c1)
            command_cpu.append(c1 - c0)
            deadline += period
            time.sleep(max(0.0, deadline - time.monotonic()))
            # By the next deadline the answers to this SYNC are in (or late: counted).
            got = feedback_after(master, sent)
            if got is not None:
                latency.append(got - sent)
            if step_at is not None and not motion_latency and abs(
                    int(master.position[0]) - moved_from) >= 10:
                motion_latency.append(float(master.last_feedback[0]) - step_at)
        wall = time.monotonic() - start
        process_cpu = time.process_time() - process0
        load = (master.bits_on_bus - bits0) / (wall * BITRATE)
        return {
            'rate_hz': rate, 'achieved_hz': steps / wall, 'measured_bus_load': load,
            'budget_bus_load': driver_budget(BITRATE, 0.05).load(rate),
            'latency_median_ms': 1e3 * float(np.median(latency)),
            'latency_p99_ms': 1e3 * float(np.percentile(latency, 99)),
            'feedback_lost_cycles': steps - len(latency),
            'command_to_motion_ms': 1e3 * motion_latency[0] if motion_latency else float('nan'),
            'command_check_cpu_us': 1e6 * float(np.mean(check_cpu)),
            'command_cpu_us': 1e6 * float(np.mean(command_cpu)),
            'full_checks': check.full_checks,
            'cycle_cpu_us': 1e6 * float(np.mean(thread_cpu)),
            'process_cpu_per_cycle_us': 1e6 * process_cpu / steps,
            'final_error_counts': float(np.max(np.abs(drive.master.position - drive.scaling
                                                      .to_counts(targets[-1])))),
            'state': drive.state.state.name}
    finally:
        master.close()
        emulation.close()


def check_side_by_side(geometry, rate=500.0):
    """The stream command check against the full one on the same stream, one thread.

    A smooth 3D move at the rack speed limit sampled at ``rate`` (0.1 mm per command at 500 Hz),
    each command checked by RackCommandValidator (as the drivers do) and by the full
    validate_rack_command warm-started from the last result, alternately, so both see the same
    machine. Returns per-command means [us], the number of full checks and whether every
    decision agreed.
    """
    from dsbeam_control.drive.commands import RackCommandValidator, validate_rack_command
    x0 = np.array([0.2, 5.0, -3.0, 20.0, 10.0])
    x1 = np.array([0.3, -10.0, 8.0, -40.0, 30.0])
    q0, q1 = rack_lengths_exact(geometry, x0), rack_lengths_exact(geometry, x1)
    count = int(np.max(np.abs(q1 - q0)) / (geometry.rack_max_velocity / rate)) + 1
    stream = [rack_lengths_exact(geometry, x0 + t * (x1 - x0)) for t in np.linspace(0, 1, count)]
    validate = RackCommandValidator(geometry)
    stream_times, full_times, last, agreed = [], [], None, True
    for q in stream:
        c0 = time.perf_counter()
        fast = validate(RACK_NAMES, q)[0]
        c1 = time.perf_counter()
        full, _, last = validate_rack_command(geometry, RACK_NAMES, q, initial=last)
        c2 = time.perf_counter()
        stream_times.append(c1 - c0)
        full_times.append(c2 - c1)
        agreed &= bool(np.array_equal(fast, full))
    return {'commands': count, 'stream_check_us': 1e6 * float(np.mean(stream_times)),
            'full_check_us': 1e6 * float(np.mean(full_times)),
            'full_checks': validate.full_checks, 'agreed': agreed}


def stack_run(rate, seconds):
    """The controller streaming to can_driver, the six emulated drives in their own process.

    Both at ``rate``; the controller moves between two goals all along. The driver's achieved
    cycle rate is its joint_states rate, counted by a separate process (loop_probe.py) over
    ``seconds``; the CPU of each process is its share of one core over the same time.
    """
    from dsbeam_control.bringup import Stack
    from dsbeam_control.cli.ros_commands import RosClient

    from dsbeam_msgs.srv import Command, MoveTo
    stack = Stack(sim=False, can=True, emulate=True, quiet=True, params=['rate:=%.1f' % rate],
                  driver_params=['rate:=%.1f' % rate])
    client = RosClient('can_benchmark')
    try:
        # As a user would if a drive faulted while the stack started: recover, enable again.
        for _ in range(3):
            response, error = client.call(Command, 'drive/enable', Command.Request(), 30.0)
            if response is not None and response.success:
                break
            client.call(Command, 'drive/recover', Command.Request(), 30.0)
            client.spin_until(lambda: False, 1.0)
        else:
            raise RuntimeError(error or response.message)
        counter = start_probe('count', 'joint_states', str(seconds))
        pids = {name: child.pid for name, child in zip(stack.names, stack.children,
                                                       strict=True)}
        pids['counter'] = counter.pid
        start = time.monotonic()
        cpu_start = {name: process_cpu_seconds(pid) for name, pid in pids.items()}
        goals = move_back_and_forth(client, MoveTo, lambda: counter.poll() is not None)
        wall = time.monotonic() - start
        cpu = {name: (process_cpu_seconds(pid) - cpu_start[name]) / wall
               for name, pid in pids.items() if name != 'counter'}
        summary = probe_summary(counter, 10.0)
    finally:
        client.close()
        stack.stop()
    return {'rate_hz': rate, 'achieved_hz': summary['rate_hz'],
            'ratio': summary['rate_hz'] / rate, 'interval_p99_ms': summary['interval_p99_ms'],
            'interval_max_ms': summary['interval_max_ms'], 'goals': goals,
            **{'cpu_%s' % name: share for name, share in cpu.items()}}


def main(argv=None):
    """Run the benchmark, print and save the table."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    parser.add_argument('--quick', action='store_true')
    parser.add_argument('--check-only', action='store_true',
                        help='only the command checks side by side (results/command_check.*)')
    args = parser.parse_args(argv)
    geometry = ArmGeometry.default()
    side = check_side_by_side(geometry)
    check_text = ('Command check side by side on one thread, %(commands)d commands of a 3D move at '
                  'the rack speed limit at 500 Hz: stream check **%(stream_check_us).0f us**, '
                  'full check %(full_check_us).0f us per command (%(full_checks)d full checks '
                  'inside the stream check; every decision agreed: %(agreed)s).' % side)
    write_results(RESULTS, 'command_check', check_text + '\n', [side])
    print(check_text)
    if args.check_only:
        return 0
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)     # as can_driver does
    seconds = 1.0 if args.quick else 4.0
    budget = driver_budget(BITRATE, 0.05, 0.05)
    limit = budget.max_rate(1.0)
    achieved, state = closed_loop(geometry, seconds)
    rows = [paced(geometry, rate, seconds) for rate in (100.0, 250.0, 300.0)]
    lines = [
        'CAN driver benchmark (%s, Python %s, %s): CanMaster + CanDrive against six emulated '
        'CiA 402 drives on the python-can virtual bus, %g s per case' % (
            platform.machine(), platform.python_version(), time.strftime('%Y-%m-%d'), seconds),
        '', check_text, '',
        'PDO mapping: %d frames and %d bits per cycle with worst-case stuffing, plus %.0f bit/s '
        'of heartbeats and status; at %d bit/s the bus carries at most **%.0f cycles/s** '
        '(100 %% load), %.0f at the 50 %% ceiling.' % (
            budget.frames_per_cycle, budget.bits_per_cycle, budget.background_bits_per_second,
            BITRATE, limit, budget.max_rate(0.5)),
        '',
        'Closed loop (next SYNC as soon as the six TPDOs are in): **%.0f cycles/s**, %.2f times '
        'the bus limit (state %s).' % (achieved, achieved / limit, state.lower()),
        '',
        '| rate [Hz] | achieved [Hz] | bus load measured / budget | SYNC to feedback median / '
        'p99 [ms] | cycles without feedback in time | command to motion [ms] | CPU per cycle: '
        'command check / whole command (check, units, RPDO frames) / cycle / whole process '
        '[us] | full checks | final error [counts] |',
        '|---|---|---|---|---|---|---|---|---|']
    for r in rows:
        lines.append('| %.0f | %.1f | %.1f %% / %.1f %% | %.3f / %.3f | %d | %.2f | %.0f / %.0f / '
                     '%.0f / %.0f | %d of %d | %.0f |' % (
                         r['rate_hz'], r['achieved_hz'], 100 * r['measured_bus_load'],
                         100 * r['budget_bus_load'], r['latency_median_ms'], r['latency_p99_ms'],
                         r['feedback_lost_cycles'], r['command_to_motion_ms'],
                         r['command_check_cpu_us'], r['command_cpu_us'], r['cycle_cpu_us'],
                         r['process_cpu_per_cycle_us'], r['full_checks'],
                         int(r['rate_hz'] * seconds), r['final_error_counts']))
    ceiling = math.floor(budget.max_rate(0.5))
    e2e = stack_run(float(ceiling), 10.0 if args.quick else 60.0)
    lines += [
        '', 'End to end at the 50 %% bus ceiling: the controller streaming at %d Hz to '
        'can_driver at %d Hz, the six emulated drives in a process of their own (can_drives, '
        'udp_multicast on loopback), all as processes, moving between two goals for %s s: the '
        'driver achieved **%.1f cycles/s = %.3f of %d** (joint_states counted by a separate '
        'process; interval p99 %.3g ms, max %.3g ms); CPU of one core: can_driver %.0f %%, '
        'controller %.0f %%, can_drives %.0f %%.' % (
            ceiling, ceiling, '10' if args.quick else '60', e2e['achieved_hz'], e2e['ratio'],
            ceiling, e2e['interval_p99_ms'], e2e['interval_max_ms'],
            100 * e2e['cpu_can_driver'], 100 * e2e['cpu_controller'],
            100 * e2e['cpu_can_drives'])]
    text = '\n'.join(lines) + '\n'
    write_results(RESULTS, 'can_end_to_end', text, [e2e])
    write_results(RESULTS, 'can', text, rows + [{
        'rate_hz': 'closed loop', 'achieved_hz': achieved, 'budget_bus_load': achieved / limit}])
    print(text)
    if not args.quick:
        update_readme_section('can-benchmark', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
