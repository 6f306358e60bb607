#!/usr/bin/env python3
"""CAN fault detection benchmark: how soon each side notices the other is gone, and a fault EMCY.

Run: ``ros2_ws/run python dsbeam_control/benchmarks/can_fault_benchmark.py [--trials N]``.
Writes ``results/can_faults.md`` and ``.csv`` beside this script and the table into
``dsbeam_control/doc/can_driver.md`` between the can-faults markers (runs of 20 trials or more).

Three faults, each over ``--trials`` trials (default 20), with the drives as a device of their
own (``can_drives`` on a loopback udp_multicast bus, SCHED_FIFO 30) where a process is killed:

- **lost master, detected by the drives**: a master process (CanMaster and CanDrive as
  can_driver runs them, CSP and CSV in turn) moves the racks at 80 % of their speed limit and is
  killed with SIGKILL; the time from the kill to each drive's 'master lost' event (its consumer
  heartbeat, 0x1016), against ``master_heartbeat_timeout``; and the rack travel from that event
  to standstill on the quick-stop ramp.
- **lost drive, detected by the master**: the drives process is killed with SIGKILL while the
  master (in this process) holds; the time from the kill to the master's safe stop naming the
  lost drives: with the feedback timeout raised above the heartbeat timeout (the heartbeat
  path, against ``heartbeat_timeout``), and with the defaults (the feedback supervision, 100 ms
  of SYNCs, answers first).
- **fault EMCY to safe stop**: a drive fault injected into emulated drives in this process
  (virtual bus); the time from the injection to the master's FAULT state and to every other
  drive reporting QUICK STOP ACTIVE.

Times are CLOCK_MONOTONIC, shared by the processes of this host.
"""

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import threading
import time

import can
import numpy as np
from dsbeam_control.benchmarking import update_readme_section, write_results
from dsbeam_control.can import cia402 as p402
from dsbeam_control.can.driver import CanDrive
from dsbeam_control.can.drives import DEFAULT_GROUP, udp_bus_options
from dsbeam_control.can.emulator import DriveEmulation
from dsbeam_control.can.master import CanMaster, MasterConfig
from dsbeam_control.can.settings import default_limits
from dsbeam_control.can.units import RackScaling
from dsbeam_control.kinematics import RACK_NAMES, ArmGeometry, rack_lengths_exact

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
RESULTS = os.path.join(HERE, 'results')
DRIVES = os.path.join(REPO, 'ros2_ws', 'install', 'dsbeam_control', 'lib', 'dsbeam_control',
                      'can_drives')
CONFIG = os.path.join(REPO, 'dsbeam_control', 'config', 'can_driver.yaml')
RATE = 250.0
HEARTBEAT_TIMEOUT = 0.2            # the master's, for the drives' heartbeats (the default)
CONSUMER_TIME = 0.25               # written to the drives (master_heartbeat_timeout default)
FEEDBACK_TIMEOUT = 0.1             # the master's, for the drives' TPDOs (the default)


def _rig(geometry, bus_factory, mode=p402.MODE_CSP, feedback_timeout=FEEDBACK_TIMEOUT):
    scaling = RackScaling(geometry.pinion_radius, 1.0, geometry.encoder_counts, [1] * 6, [0] * 6)
    cpm = scaling.counts_per_metre
    limits = default_limits(geometry)
    soft = [tuple(sorted(scaling.to_counts(limits[:, k])[j] for k in (0, 1))) for j in range(6)]
    config = MasterConfig(tuple(range(1, 7)), RATE, mode=mode, soft_limits=tuple(soft),
                          max_velocity=int(1.2 * geometry.rack_max_velocity * cpm),
                          quick_stop_deceleration=int(geometry.rack_max_acceleration * cpm),
                          heartbeat_timeout=HEARTBEAT_TIMEOUT, feedback_timeout=feedback_timeout,
                          master_heartbeat_timeout=CONSUMER_TIME, boot_timeout=10.0)
    master = CanMaster(bus_factory, config)
    master.start_up()
    return master, CanDrive(master, geometry, scaling, limits, 0.5), scaling


def _pace(drive, seconds, each=None):
    period, deadline = 1.0 / RATE, time.monotonic()
    end = deadline + seconds
    while deadline < end:
        if each is not None:
            each()
        drive.tick(time.monotonic())
        deadline += period
        time.sleep(max(0.0, deadline - time.monotonic()))


def _finish(drive, operation, timeout=5.0):
    end = time.monotonic() + timeout
    while not operation.done and time.monotonic() < end:
        _pace(drive, 0.004)
    return operation.result


def master_child(port, mode):
    """The killed master: enable, then move the racks at speed until killed."""
    geometry = ArmGeometry.default()
    master, drive, scaling = _rig(geometry, lambda: can.Bus(
        interface='udp_multicast', channel=DEFAULT_GROUP, **udp_bus_options(port)), mode)
    _pace(drive, 0.1)
    result = _finish(drive, drive.recover()) if drive.state.state.name == 'FAULT' else None
    result = _finish(drive, drive.enable())
    if not result[0]:
        print(json.dumps({'error': result[2]}), flush=True)
        return 1
    start = scaling.to_metres(master.position)
    goal = rack_lengths_exact(geometry, [0.25 if start[0] < 0.22 else 0.2, 0, 0, 0, 0])
    speed = 0.8 * geometry.rack_max_velocity
    steps = int(np.max(np.abs(goal - start)) / speed * RATE)
    velocity = (goal - start) / steps * RATE
    k = [0]

    def each():
        k[0] = min(k[0] + 1, steps)
        drive.command(drive.now, RACK_NAMES, start + (goal - start) * k[0] / steps, velocity)
        if k[0] == steps // 3:
            print(json.dumps({'moving': time.monotonic()}), flush=True)
    _pace(drive, 60.0, each)
    return 0


class DrivesProcess:
    """can_drives in its own process, its events read by a thread."""

    def __init__(self, port):
        self.proc = subprocess.Popen([DRIVES, '--channel', DEFAULT_GROUP, '--port', str(port),
                                      '--priority', '30', '--params-file', CONFIG],
                                     stdout=subprocess.PIPE, text=True, start_new_session=True)
        self.events = []
        threading.Thread(target=self._read, daemon=True).start()
        self.wait(lambda e: 'ready' in e, 20.0)

    def _read(self):
        for line in self.proc.stdout:
            if line.startswith('{'):
                self.events.append(json.loads(line))

    def wait(self, predicate, timeout):
        """The events matching ``predicate`` once there are any (RuntimeError after timeout)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            found = [e for e in list(self.events) if predicate(e)]
            if found:
                return found
            time.sleep(0.005)
        raise RuntimeError('can_drives: no such event within %g s' % timeout)

    def kill(self):
        """SIGKILL: a power loss of the drives."""
        os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(5.0)


def lost_master_trials(trials, port):
    """Kill a streaming master; (mode, detection [s] max over drives, travel after [m])."""
    geometry = ArmGeometry.default()
    metres_per_count = 1.0 / RackScaling(geometry.pinion_radius, 1.0, geometry.encoder_counts,
                                         [1] * 6, [0] * 6).counts_per_metre
    drives = DrivesProcess(port)
    out = []
    try:
        for trial in range(trials):
            mode = (p402.MODE_CSP, p402.MODE_CSV)[trial % 2]
            seen = len(drives.events)
            child = subprocess.Popen([sys.executable, __file__, '--child-master', str(port),
                                      str(mode)], stdout=subprocess.PIPE, text=True,
                                     start_new_session=True)
            line = child.stdout.readline()
            if 'moving' not in line:
                raise RuntimeError('master child: %s' % line)
            time.sleep(0.1)
            os.killpg(child.pid, signal.SIGKILL)
            killed = time.monotonic()
            child.wait(5.0)
            end = time.monotonic() + 5.0
            while sum(e.get('event') == 'standstill' for e in drives.events[seen:]) < 6:
                if time.monotonic() > end:
                    raise RuntimeError('the drives did not all stop: %s' % drives.events[seen:])
                time.sleep(0.005)
            new = drives.events[seen:]
            lost = {e['node']: e for e in new if e.get('event') == 'master lost'}
            still = {e['node']: e for e in new if e.get('event') == 'standstill'}
            detection = max(e['t'] for e in lost.values()) - killed
            travel = max(abs(still[n]['position'] - lost[n]['position']) for n in lost)
            out.append({'mode': 'csp' if mode == p402.MODE_CSP else 'csv',
                        'detection_s': detection, 'travel_after_m': travel * metres_per_count,
                        'velocity_at_loss': max(abs(e['velocity']) for e in lost.values())
                        * metres_per_count})
            print('  lost master %2d (%s): %.1f ms' % (trial + 1, out[-1]['mode'],
                                                      1e3 * detection), flush=True)
    finally:
        drives.kill()
    return out


def lost_drive_trials(trials, port, feedback_timeout):
    """Kill the drives process under a holding master; detection [s] of each trial.

    Whichever supervision trips first: the TPDO feedback (``feedback_timeout`` of SYNCs) or
    the heartbeat (``heartbeat_timeout``); both mean the drive is gone.
    """
    geometry = ArmGeometry.default()
    out = []
    for trial in range(trials):
        drives = DrivesProcess(port)
        master = None
        try:
            master, drive, _ = _rig(geometry, lambda: can.Bus(
                interface='udp_multicast', channel=DEFAULT_GROUP, **udp_bus_options(port)),
                feedback_timeout=feedback_timeout)
            _pace(drive, 0.1)
            if not _finish(drive, drive.enable())[0]:
                raise RuntimeError('enable failed: %s' % drive.state.message)
            _pace(drive, 0.2)
            drives.kill()
            killed = time.monotonic()
            end = killed + 3.0
            while drive.state.state.name != 'FAULT' and time.monotonic() < end:
                _pace(drive, 0.004)
            detection = time.monotonic() - killed
            message = drive.state.message
            if 'lost' not in message and 'no PDO feedback' not in message:
                raise RuntimeError('not a lost drive: %s' % message)
            out.append({'detection_s': detection, 'feedback_timeout_s': feedback_timeout,
                        'by': 'heartbeat' if 'lost' in message else 'feedback',
                        'message': message})
            print('  lost drive %2d: %.1f ms' % (trial + 1, 1e3 * detection), flush=True)
        finally:
            if master is not None:
                master.close()
            if drives.proc.poll() is None:
                drives.kill()
    return out


def emcy_trials(trials):
    """Inject a drive fault; (to FAULT [s], to every other drive in QUICK STOP ACTIVE [s])."""
    geometry = ArmGeometry.default()
    out = []
    for trial in range(trials):
        channel = 'dsbeam_fault_bench_%d' % trial
        scaling = RackScaling(geometry.pinion_radius, 1.0, geometry.encoder_counts, [1] * 6,
                              [0] * 6)
        q0 = scaling.to_counts(rack_lengths_exact(geometry, [0.2, 0, 0, 0, 0]))
        emulation = DriveEmulation(channel, tuple(range(1, 7)), q0, max_velocity=20000)
        master = None
        try:
            master, drive, _ = _rig(geometry, lambda name=channel: can.Bus(
                interface='virtual', channel=name, receive_own_messages=False))
            _pace(drive, 0.1)
            _finish(drive, drive.enable())
            _pace(drive, 0.1)
            faulted = 1 + trial % 6
            injected = time.monotonic()
            emulation.inject_fault(faulted)
            to_fault = to_hold = None
            while to_hold is None and time.monotonic() < injected + 2.0:
                _pace(drive, 0.004)
                now = time.monotonic()
                if to_fault is None and drive.state.state.name == 'FAULT':
                    to_fault = now - injected
                states = [d.power for n, d in emulation.drives.items() if n != faulted]
                if to_fault is not None and all(s == p402.PowerState.QUICK_STOP_ACTIVE
                                                for s in states):
                    to_hold = now - injected
            out.append({'to_fault_s': to_fault, 'to_quick_stop_s': to_hold})
        finally:
            if master is not None:
                master.close()
            emulation.close()
    return out


def _stats(values):
    v = np.asarray(values, dtype=float)
    return float(np.median(v)), float(np.percentile(v, 99)), float(v.max())


def main(argv=None):
    """Run the three fault cases, print and save the table."""
    parser = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    parser.add_argument('--trials', type=int, default=20)
    parser.add_argument('--child-master', nargs=2, type=int, metavar=('PORT', 'MODE'),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child_master:
        return master_child(*args.child_master)
    port = 30000 + os.getpid() % 20000
    print('lost master (%d trials)' % args.trials, flush=True)
    master_rows = lost_master_trials(args.trials, port)
    print('lost drive, heartbeat (%d trials)' % args.trials, flush=True)
    heartbeat_rows = lost_drive_trials(args.trials, port + 1, 0.5)
    print('lost drive, defaults (%d trials)' % args.trials, flush=True)
    drive_rows = lost_drive_trials(args.trials, port + 1, FEEDBACK_TIMEOUT)
    print('fault EMCY (%d trials)' % args.trials, flush=True)
    emcy_rows = emcy_trials(args.trials)
    m = _stats([r['detection_s'] for r in master_rows])
    h = _stats([r['detection_s'] for r in heartbeat_rows])
    d = _stats([r['detection_s'] for r in drive_rows])
    by = sorted({r['by'] for r in drive_rows})
    f = _stats([r['to_fault_s'] for r in emcy_rows])
    q = _stats([r['to_quick_stop_s'] for r in emcy_rows])
    travel = max(r['travel_after_m'] for r in master_rows)
    speed = max(r['velocity_at_loss'] for r in master_rows)
    lines = [
        'CAN fault detection benchmark (%s, Python %s, %s): %d trials per fault; the drives as '
        'a process of their own (can_drives, udp_multicast on loopback, SCHED_FIFO 30) where '
        'one is killed; the master at %g Hz' % (platform.machine(), platform.python_version(),
                                               time.strftime('%Y-%m-%d'), args.trials, RATE),
        '',
        '| fault | detected by | configured timeout [ms] | median [ms] | p99 [ms] | max [ms] |',
        '|---|---|---|---|---|---|',
        '| master killed (SIGKILL) while moving, CSP and CSV in turn | each drive (consumer '
        'heartbeat), the last of six | %.0f | %.1f | %.1f | %.1f |' % ((1e3 * CONSUMER_TIME,)
                                                                      + tuple(1e3 * x for x in m)),
        '| drives process killed (SIGKILL), feedback timeout raised to 500 ms | the master: '
        'heartbeat at its read horizon | %.0f | %.1f | %.1f | %.1f |' % (
            (1e3 * HEARTBEAT_TIMEOUT,) + tuple(1e3 * x for x in h)),
        '| drives process killed (SIGKILL), default timeouts | the master: %s | %.0f | %.1f | '
        '%.1f | %.1f |' % ((' and '.join(by), 1e3 * FEEDBACK_TIMEOUT) + tuple(
            1e3 * x for x in d)),
        '| drive fault: EMCY to the master\'s safe stop | the master | one cycle (%.0f) | %.1f '
        '| %.1f | %.1f |' % ((1e3 / RATE,) + tuple(1e3 * x for x in f)),
        '| drive fault: EMCY to every other drive in QUICK STOP ACTIVE | the drives | - | %.1f '
        '| %.1f | %.1f |' % tuple(1e3 * x for x in q),
        '',
        'After the lost master was detected the racks braked on the quick-stop ramp: at most '
        '**%.2f mm** from a top speed of %.1f mm/s at the detection (the ramp\'s %.2f mm).' % (
            1e3 * travel, 1e3 * speed, 1e3 * speed ** 2 / (2 * ArmGeometry.default()
                                                         .rack_max_acceleration))]
    text = '\n'.join(lines) + '\n'
    write_results(RESULTS, 'can_faults', text, master_rows + heartbeat_rows + drive_rows
                  + emcy_rows)
    print(text)
    if args.trials >= 20:
        update_readme_section('can-faults', text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
