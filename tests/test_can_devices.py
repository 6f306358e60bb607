"""The emulated drives as devices of their own: can_drives and can_driver in separate processes.

They meet on a python-can ``udp_multicast`` bus that stays on this host (hop limit 0), as a
master meets real drives on a cable, so either can be killed apart from the other:

- ``kill -9`` of can_driver mid-motion (CSP and CSV): every drive detects the lost master by
  its consumer heartbeat time (0x1016), quick-stops on its ramp and holds; a new can_driver
  takes them over without a jump;
- ``kill -9`` of one drives process (a power loss of three drives): can_driver names the lost
  drives, the others hold; restarted, they boot up and ``recover`` configures them again.
"""

import json
import os
import signal
import threading
import time

import numpy as np
import pytest
from ros_helpers import HERE, DriveClient, spin_until

REPO = os.path.dirname(HERE)
LIB = os.path.join(REPO, 'ros2_ws', 'install', 'dsbeam_control', 'lib', 'dsbeam_control')
CONFIG = os.path.join(REPO, 'dsbeam_control', 'config', 'can_driver.yaml')
GROUP = '239.74.163.2'
CONSUMER_TIME = 0.25             # master_heartbeat_timeout, the default
# Beyond the consumer time: the drives' serving loop polls every 5 ms; the last heartbeat left
# up to a heartbeat period (50 ms) before the kill.
DETECTION_MARGIN = 0.1


def _port():
    return 21000 + (os.getpid() * 7 + int(os.environ['ROS_DOMAIN_ID'])) % 30000


class Drives:
    """One can_drives process and the events it prints."""

    def __init__(self, child_process, port, node_ids=(1, 2, 3, 4, 5, 6)):
        self.proc = child_process([os.path.join(LIB, 'can_drives'), '--channel', GROUP,
                                   '--port', str(port), '--priority', '30', '--params-file',
                                   CONFIG, '--node-ids'] + [str(n) for n in node_ids])
        self.events = []
        # A reader thread: select() on a buffered text pipe misses lines already read ahead.
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        assert self.wait(lambda e: 'ready' in e, 20.0), 'can_drives did not start'

    def _read(self):
        for line in self.proc.proc.stdout:
            if line.startswith('{'):
                self.events.append(json.loads(line))

    def wait(self, predicate, timeout):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(predicate(e) for e in self.events):
                return True
            time.sleep(0.01)
        return False

    def of(self, name):
        return [e for e in self.events if e.get('event') == name]


def _driver(child_process, port, mode='csp', extra=('heartbeat_timeout:=0.3',)):
    return child_process([os.path.join(LIB, 'can_driver'), '--ros-args', '--params-file', CONFIG,
                          '-p', 'interface:=udp_multicast', '-p', 'channel:=' + GROUP,
                          '-p', 'udp_port:=%d' % port, '-p', 'mode:=' + mode,
                          '-p', 'watchdog_timeout:=0.5', '-p', 'feedback_timeout:=0.5']
                         + [a for p in extra for a in ('-p', p)])


def _up(client, driver):
    client.joints.clear()
    client.status.clear()
    assert spin_until(client.executor, lambda: client.joints and client.status, 20.0), (
        'can_driver did not come up: ' + driver.stop())


def _racks_stamped_after(client, since, timeout=10.0):
    """Positions of the first joint_states stamped after ``since`` (time.time()).

    A sample the killed driver had in flight can still reach the client after it cleared its
    list (it was found there, 713 counts behind where the drives stopped): it is not the new
    driver's.
    """
    def fresh():
        return [m for m in client.joints
                if m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec >= since]
    assert spin_until(client.executor, fresh, timeout), 'no joint_states of the new can_driver'
    return np.array(fresh()[0].position)


@pytest.mark.ros
@pytest.mark.parametrize('mode', ['csp', 'csv'])
def test_kill_9_of_can_driver_mid_motion_quick_stops_every_drive(ros_context, child_process,
                                                                 mode):
    from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
    g = ArmGeometry.default()
    port = _port()
    drives = Drives(child_process, port)
    driver = _driver(child_process, port, mode)
    client = DriveClient(ros_context)
    try:
        _up(client, driver)
        assert client.command('enable').success
        start = client.racks()
        goal = rack_lengths_exact(g, [0.24, 0.0, 0.0, 0.0, 0.0])
        speed = 0.8 * g.rack_max_velocity
        steps = int(np.max(np.abs(goal - start)) / speed * 100)
        for k in range(1, steps // 2):                    # half way, at speed, then the kill
            q = start + (goal - start) * k / steps
            client.send(q, velocity=(goal - start) / steps * 100)
            client.spin_for(0.01)
        at_kill = client.racks()
        os.killpg(driver.proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        driver.proc.wait(5.0)
        assert drives.wait(lambda e: len(drives.of('standstill')) >= 6, 5.0), drives.events
        lost = {e['node']: e for e in drives.of('master lost')}
        assert sorted(lost) == [1, 2, 3, 4, 5, 6]
        assert max(e['t'] for e in lost.values()) - killed <= CONSUMER_TIME + DETECTION_MARGIN
        stopped = {e['node']: e for e in drives.of('standstill')}
        assert all(e['state'] == 'QUICK_STOP_ACTIVE' for e in stopped.values())
        # Travel after the last command: the speed over the detection time, then the ramp.
        cpm = 1 / g.encoder_step
        vmax, decel = 1.2 * g.rack_max_velocity, g.rack_max_acceleration
        bound = vmax * (CONSUMER_TIME + DETECTION_MARGIN) + vmax ** 2 / (2 * decel)
        kill_counts = np.round(at_kill * cpm)
        travel = np.array([stopped[n]['position'] for n in range(1, 7)]) - kill_counts
        assert np.all(np.abs(travel) <= bound * cpm + 2), (travel / cpm, bound)
        # A new can_driver: the racks where the drives stopped, and no jump when enabled.
        restarted = time.time()
        driver = _driver(child_process, port, mode)
        _up(client, driver)
        held = _racks_stamped_after(client, restarted)
        np.testing.assert_allclose(held * cpm, [stopped[n]['position'] for n in range(1, 7)],
                                   atol=1.5)
        assert client.command('enable').success
        client.spin_for(1.0)
        assert np.max(np.abs(client.racks() - held)) <= 2 * g.encoder_step
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


@pytest.mark.ros
def test_kill_9_of_a_drives_process_is_a_power_loss_and_recover_takes_them_back(
        ros_context, child_process):
    port = _port() + 1
    first = Drives(child_process, port, (1, 2, 3))
    Drives(child_process, port, (4, 5, 6))
    driver = _driver(child_process, port)
    client = DriveClient(ros_context)
    try:
        _up(client, driver)
        assert client.command('enable').success
        os.killpg(first.proc.proc.pid, signal.SIGKILL)
        killed = time.monotonic()
        assert spin_until(client.executor, lambda: list(client.status[-1].rack_state[:3]) == [
            3, 3, 3], 3.0)
        seen = time.monotonic() - killed
        status = client.status[-1]
        assert status.state == 3 and 'lost' in status.message, status.message
        assert seen <= 0.3 + 0.25, seen                # heartbeat_timeout, status on change
        assert list(status.rack_state[3:]) == [2, 2, 2]  # the others hold (quick stop active)
        assert not client.command('recover').success     # still lost
        Drives(child_process, port, (1, 2, 3))            # power back: boot-up
        client.spin_for(0.3)
        response = client.command('recover')
        assert response.success, response.message
        assert client.command('enable').success
        assert spin_until(client.executor, lambda: list(client.status[-1].rack_state) == [2] * 6,
                          3.0)
    finally:
        client.executor.shutdown()
        client.node.destroy_node()


@pytest.mark.ros
def test_a_master_not_scheduled_for_longer_than_its_heartbeat_timeout_does_not_trip(
        ros_context, child_process):
    # A loaded host: can_driver stopped (SIGSTOP) for 0.3 s, three times its heartbeat timeout
    # of 0.1 s, while the drives beat on. It judges the heartbeats at what it has read, so it
    # does not declare them lost; the drives' consumer time (0.6 s) is longer than the stop.
    port = _port() + 2
    drives = Drives(child_process, port)
    driver = _driver(child_process, port, extra=('heartbeat_timeout:=0.1',
                                                 'master_heartbeat_timeout:=0.6'))
    client = DriveClient(ros_context)
    try:
        _up(client, driver)
        assert client.command('enable').success
        client.spin_for(0.5)
        for _ in range(3):
            os.kill(driver.proc.pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(driver.proc.pid, signal.SIGCONT)
            client.spin_for(0.7)
        assert all(s.state == 2 for s in client.status[-5:]), client.status[-1].message
        assert not any('lost' in s.message for s in client.status), [
            s.message for s in client.status if s.message]
        assert not drives.of('master lost')
    finally:
        client.executor.shutdown()
        client.node.destroy_node()
