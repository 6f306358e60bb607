"""can_driver: the six rack servos over CAN (CANopen CiA 402), behind the simulator's interfaces.

- subscribes ``rack_command`` (dsbeam_msgs/RackCommand);
- publishes ``joint_states`` (sensor_msgs/JointState, six racks, from drive feedback) at
  ``rate`` and ``drive_status`` (dsbeam_msgs/DriveStatus, on change and at 10 Hz, with
  the measured bus load);
- serves ``drive/{enable,disable,stop,recover,home}`` (dsbeam_msgs/Command);
- publishes ``~/emcy`` (dsbeam_msgs/DriveEmergency), one per EMCY frame;
- with ``emulate:=true``: emulated drives in this process on the ``virtual`` bus, and
  ``can_driver/inject_fault`` (dsbeam_msgs/InjectFault, served by the services node).

Every name is relative: ``--ros-args -r __ns:=/left`` moves the whole interface under ``/left``.
"""

import sys
import threading
import time

import numpy as np
from rclpy.duration import Duration
from sensor_msgs.msg import JointState

from dsbeam_msgs.msg import DriveEmergency, DriveStatus, ErrorCode, RackCommand
from dsbeam_msgs.srv import Command, InjectFault

from ..drive.commands import CommandError
from ..drive.sources import CommandInbox
from ..kinematics import RACK_NAMES, ArmGeometry, GeometryError
from ..node_tools import (
    STREAM_DEPTH,
    GuardedNode,
    command_sources_warning,
    run_node,
)
from ..polled import PolledSubscription
from ..stream_codec import Decoder, Encoder
from . import protocol as co
from .settings import DriverSettings, SettingsError, declare_parameters


class CanDriverNode(GuardedNode):
    """Thin ROS glue around CanMaster (protocol) and CanDrive (policy)."""

    def __init__(self):
        # Built once the parameters are read; destroy_node closes what was built.
        self.drive = self.master = self.emulation = None
        super().__init__('can_driver')
        declare_parameters(self, self._apply_parameter)
        # A process-wide setting, so the node that owns the process sets it (see master.py).
        sys.setswitchinterval(self.get_parameter('gil_switch_interval').value)
        try:
            path = self.get_parameter('geometry_file').value
            self.geometry = ArmGeometry.load(path) if path else ArmGeometry.default()
            self.settings = DriverSettings.from_node(self, self.geometry)
            self.emulation, self.master, self.drive = self.settings.start()
        except (GeometryError, SettingsError) as exc:
            raise SystemExit('can_driver: %s' % exc) from None
        s = self.settings
        self.joint_pub = self.create_publisher(JointState, 'joint_states', STREAM_DEPTH)
        self.status_pub = self.create_publisher(DriveStatus, 'drive_status', 10)
        self.emcy_pub = self.create_publisher(DriveEmergency, '~/emcy', 10)
        # This node runs on a single-threaded executor (the multi-threaded one falls short of
        # 250 cycles/s here: benchmarks/can_executor_check.py). The cycle takes the commands
        # itself (polled, raw: no executor turn per command, no message objects; polled.py,
        # stream_codec.py) and applies the newest; the services live on DriveServices, spun by
        # a second thread, and wait for the cycle.
        self.inbox = CommandInbox(time.monotonic)
        self._commands = PolledSubscription(self, RackCommand, 'rack_command', 10, raw=True,
                                            reliable=False)
        self._decode = Decoder()
        self._joint_encoder = Encoder('', RACK_NAMES)
        self._no_effort = np.zeros(0)
        self._last_status = None
        self._load_mark = (time.monotonic(), 0)
        self.bus_load = 0.0
        self.create_timer(1.0 / s.rate, self._cycle)
        self.create_timer(0.1, self._publish_status)
        self.get_logger().info(
            'can_driver ready: %s %s at %d bit/s, drives %s, %s at %.6g Hz, worst-case bus '
            'load %.1f %% (ceiling %.0f %%)%s' % (
                s.interface, s.channel, s.bitrate, list(s.node_ids), s.mode_name, s.rate,
                100 * s.budget.load(s.rate), 100 * s.bus_load_ceiling,
                ', emulated drives' if self.emulation else ''))

    def _apply_parameter(self, name, value):
        # Only watchdog_timeout changes at run time (the rest are read-only).
        if name == 'watchdog_timeout' and self.drive is not None:
            self.drive.state.watchdog_timeout = value

    # ------------------------------------------------------------------------------ the cycle
    def _cycle(self):
        self._commands.take(self._on_command)
        msg, refused = self.inbox.take()
        if refused is not None:
            self.drive.refused_commands += 1
            self._log_refusal(refused)
        elif msg is not None:
            self._apply_command(msg)
        self.drive.tick(time.monotonic())
        if not self.master.has_feedback():
            return   # no rack position is known before every drive has answered a SYNC
        positions, velocities = self.drive.feedback()
        # The node's ROS time is the system clock (use_sim_time is refused, node_tools), read
        # without the Time object rclpy's Clock.now builds per call.
        sec, nanosec = divmod(time.time_ns(), 1_000_000_000)
        self.joint_pub.publish(self._joint_encoder.encode(sec, nanosec, positions, velocities,
                                                          self._no_effort))
        if (self.drive.state.state, self.drive.state.watchdog_tripped) != self._last_status:
            self._publish_status()

    def _on_command(self, raw, info):
        try:
            self.inbox.put(self._decode(raw), info)   # the cycle applies the newest one
        except ValueError as exc:                     # bytes that are no RackCommand
            self.drive.refused_commands += 1
            self._log_refusal(exc)

    def _apply_command(self, msg):
        try:
            ok, code, reason = self.drive.command(
                time.monotonic(), msg.name, msg.first, msg.second, msg.third, msg.stamp)
        except CommandError as exc:
            ok, code, reason = False, ErrorCode.OUT_OF_LIMITS, str(exc)
        if not ok and code == ErrorCode.OUT_OF_LIMITS:
            self._log_refusal(reason)

    def _log_refusal(self, reason):
        self.get_logger().warning('rack command refused (%d so far): %s'
                                  % (self.drive.refused_commands, reason),
                                  throttle_duration_sec=1.0)

    def _publish_status(self):
        now = time.monotonic()
        mark_time, mark_bits = self._load_mark
        bits = self.master.bits_on_bus
        if now - mark_time >= 0.5:
            self.bus_load = (bits - mark_bits) / ((now - mark_time) * self.settings.bitrate)
            self._load_mark = (now, bits)
        while self.master.emcy_events:
            self._publish_emcy(*self.master.emcy_events.popleft())
        state = self.drive.state
        msg = DriveStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'dsbeam_base'
        msg.state = int(state.state)
        msg.name = list(RACK_NAMES)
        msg.rack_state = self.drive.rack_states()
        msg.rack_error_code = [int(c) for c in self.master.error_code]
        msg.watchdog_tripped = state.watchdog_tripped
        msg.bus_load = float(self.bus_load)
        msg.message = state.message + command_sources_warning(
            self, 'rack_command', self.inbox.sources.live(now))
        self.status_pub.publish(msg)
        self._last_status = (state.state, state.watchdog_tripped)

    def _publish_emcy(self, stamp, node_id, code, register):
        rack = RACK_NAMES[self.master.node_ids.index(node_id)]
        msg = DriveEmergency(rack=rack, node_id=node_id, error_code=code,
                             error_register=register, description=co.emcy_name(code))
        # The frame's receive time (monotonic) on the node's clock.
        age = Duration(seconds=max(0.0, time.monotonic() - stamp))
        msg.header.stamp = (self.get_clock().now() - age).to_msg()
        msg.header.frame_id = 'dsbeam_base'
        self.emcy_pub.publish(msg)
        if code:
            self.get_logger().error('EMCY from %s (node %d): 0x%04X %s'
                                    % (rack, node_id, code, msg.description))
        else:
            self.get_logger().info('EMCY error reset from %s (node %d)' % (rack, node_id))

    def destroy_node(self):
        """Stop the bus threads (and the emulated drives) before the node goes."""
        if self.master is not None:
            self.master.close()
        if self.emulation is not None:
            self.emulation.close()
        return super().destroy_node()


class DriveServices(GuardedNode):
    """The drive services of can_driver, on their own node and thread.

    Each service starts a drive operation (carried out by the driver's cycle) and waits for its
    end with a timeout: the cycle thread never waits on a service.
    """

    def __init__(self, driver):
        super().__init__('can_driver_services')
        self.driver = driver
        for name in ('enable', 'disable', 'stop', 'recover', 'home'):
            self.create_service(Command, 'drive/' + name, self._drive_service(name))
        if driver.emulation is not None:
            self.create_service(InjectFault, 'can_driver/inject_fault', self._on_inject)

    def _drive_service(self, name):
        drive, settings = self.driver.drive, self.driver.settings

        def handle(request, response):
            done, box = threading.Event(), []

            def finish(result):
                box.append(result)
                done.set()
            args = (settings.home_length,) if name == 'home' else ()
            getattr(drive, name)(*args, on_done=finish)
            if done.wait(timeout=5.0):
                response.success, response.error_code, response.message = box[0]
            else:
                response.success, response.error_code = False, ErrorCode.TIMEOUT
                response.message = '%s: the drive cycle did not finish it within 5 s' % name
            return response
        return handle

    def _on_inject(self, request, response):
        try:
            response.message = self.driver.settings.inject(
                self.driver.emulation, request.fault, request.rack, request.error_code)
            response.success, response.error_code = True, ErrorCode.SUCCESS
        except ValueError as exc:
            response.success, response.error_code = False, ErrorCode.INVALID_INPUT
            response.message = str(exc)
        return response


def main(args=None):
    """Run the CAN driver node (``ros2 run dsbeam_control can_driver``)."""
    run_node(CanDriverNode, args, companion=DriveServices)

