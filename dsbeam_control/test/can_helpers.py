"""A master, the drive policy and emulated drives on a private virtual bus, stepped by the test."""

import itertools
import time

import can
import numpy as np
from dsbeam_control.can.driver import CanDrive
from dsbeam_control.can.emulator import DriveEmulation
from dsbeam_control.can.master import CanMaster, MasterConfig
from dsbeam_control.can.settings import default_limits
from dsbeam_control.can.units import RackScaling
from dsbeam_control.kinematics import rack_lengths_exact

NODE_IDS = (1, 2, 3, 4, 5, 6)
RATE = 250.0
_channels = itertools.count()


class Rig:
    """Emulated drives, master and CanDrive on one virtual channel; cycles paced like a timer."""

    def __init__(self, geometry, mode=8, start_length=0.2, node_ids=NODE_IDS, drive_ids=None,
                 drive_args=None, udp_port=None, **config):
        self.geometry = geometry
        self.channel = 'dsbeam_test_%d' % next(_channels)
        # udp_port: the drives and the master on a loopback udp_multicast bus instead.
        self.bus_args = {'interface': 'virtual', 'channel': self.channel,
                         'receive_own_messages': False}
        if udp_port is not None:
            from dsbeam_control.can.drives import DEFAULT_GROUP, udp_bus_options
            self.bus_args = {'interface': 'udp_multicast', 'channel': DEFAULT_GROUP,
                             **udp_bus_options(udp_port)}
        self.scaling = RackScaling(geometry.pinion_radius, 1.0, geometry.encoder_counts,
                                   [1, 1, -1, 1, 1, -1], [0, 0, 500, 0, 0, -300])
        self.q_start = rack_lengths_exact(geometry, [start_length, 0, 0, 0, 0])
        cpm = self.scaling.counts_per_metre
        self.limits = default_limits(geometry)
        counts_limits = [tuple(sorted(self.scaling.to_counts(self.limits[:, k])[j]
                                      for k in (0, 1))) for j in range(6)]
        ids = tuple(drive_ids or node_ids)
        bus = dict(self.bus_args)
        interface, channel = bus.pop('interface'), bus.pop('channel')
        self.emulation = DriveEmulation(channel, ids, self.scaling.to_counts(self.q_start)
                                        [:len(ids)], interface=interface, bus_options=bus,
                                        max_velocity=int(0.06 * cpm), **(drive_args or {}))
        defaults = dict(mode=mode, soft_limits=tuple(counts_limits),
                        max_velocity=int(0.06 * cpm), profile_velocity=int(0.05 * cpm),
                        profile_acceleration=int(0.5 * cpm), quick_stop_deceleration=int(0.5 * cpm))
        defaults.update(config)
        self.config = MasterConfig(tuple(node_ids), RATE, **defaults)
        self.master = CanMaster(self.open_bus, self.config)
        self.drive = None

    def open_bus(self):
        """A new bus on the rig's channel (the master's factory)."""
        return can.Bus(**self.bus_args)

    def start(self):
        """Start the master up and build the drive; cycle briefly; return self."""
        self.master.start_up()
        self.drive = CanDrive(self.master, self.geometry, self.scaling, self.limits, 0.2)
        self.run(0.05)
        return self

    def run(self, seconds, each=None, lockstep=False):
        """Cycles at RATE for ``seconds`` (absolute deadlines, like a timer).

        ``lockstep``: the drive policy's clock advances by exactly one period per cycle (never
        ahead of the real one), and each SYNC's feedback from every drive is awaited (at most
        a second) before the next cycle. A test of how feedback follows the commands then
        counts SYNCs, not how this thread and the emulation's were scheduled on a loaded
        machine (a late cycle of a real-time loop is the loop tests' subject, not this one).
        """
        period = 1.0 / RATE
        deadline = time.monotonic()
        end = deadline + seconds
        while deadline < end:
            if each is not None:
                each()
            self.drive.tick(deadline if lockstep else time.monotonic())
            if lockstep:
                self.wait_for_feedback()
            deadline += period
            time.sleep(max(0.0, deadline - time.monotonic()))

    def wait_for_feedback(self, timeout=1.0):
        """Wait until every drive's motion feedback arrived since the last SYNC; whether it did."""
        m, end = self.master, time.monotonic() + timeout
        while not np.all(m.feedback_cycle >= m.counters['cycles']):
            if time.monotonic() > end:
                return False
            time.sleep(2e-4)
        return True

    def finish(self, operation, timeout=3.0):
        """Cycle until ``operation`` is done; its result."""
        end = time.monotonic() + timeout
        while not operation.done and time.monotonic() < end:
            self.run(1.0 / RATE)
        assert operation.done, 'operation %s did not finish' % operation.name
        return operation.result

    def positions(self):
        """Rack positions from the drive feedback (6,) [m]."""
        return self.drive.feedback()[0]

    def close(self):
        """Release the master and the emulated drives."""
        self.master.close()
        self.emulation.close()


def ramp(start, end, steps):
    """Positions (steps, 6) from start to end, smooth (cosine)."""
    s = (1 - np.cos(np.linspace(0, np.pi, steps))) / 2
    return start[None] + s[:, None] * (end - start)[None]
