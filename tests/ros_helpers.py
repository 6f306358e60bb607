"""Helpers of the cross-package tests: spinning with a deadline, child processes by id."""

import os
import signal
import subprocess
import time

import numpy as np
from dsbeam_control.spinning import (  # noqa: F401 (spin_until: re-exported to the tests)
    AwakeDeadline,
    call_with_resend,
    spin_for,
    spin_until,
)

HERE = os.path.dirname(os.path.abspath(__file__))
RACKS = ['rack_p0', 'rack_p1', 'rack_p2', 'rack_c0', 'rack_c1', 'rack_c2']
STREAM_CATCH_UP = 0.1   # [s] of path a stream makes up after a stall of the test process


def call_service(executor, client, request, timeout, resend=3.0):
    """Call a service with resends (dsbeam_control.spinning.call_with_resend); the response or None.

    Only for requests that may run twice (idempotent, or a goal that replaces itself).
    """
    return call_with_resend(executor, client, request, timeout, resend)[0]


def controller_diagnostic_name(node, controller='controller'):
    """The DiagnosticStatus name of the node ``controller`` in ``node``'s namespace."""
    from dsbeam_control.controller.node import diagnostic_name
    return diagnostic_name(node.get_namespace().rstrip('/') + '/' + controller)


def wait_for_controller_mode(node, executor, wanted, timeout=10.0, controller='controller'):
    """Spin until the diagnostics of ``controller`` report mode ``wanted`` (sent on change)."""
    from diagnostic_msgs.msg import DiagnosticArray
    modes = []
    name = controller_diagnostic_name(node, controller)

    def note(msg):
        for status in msg.status:
            if status.name == name:
                modes.extend(kv.value for kv in status.values if kv.key == 'mode')
    sub = node.create_subscription(DiagnosticArray, 'diagnostics', note, 50)
    try:
        return spin_until(executor, lambda: modes and modes[-1] == wanted, timeout)
    finally:
        node.destroy_subscription(sub)


def run_cli(*argv, timeout=60):
    """Run ``dsbeam ARGV``; return (CompletedProcess, its last JSON line or None, seconds)."""
    import json
    import shutil
    start = time.monotonic()
    proc = subprocess.run([shutil.which('dsbeam'), *argv], capture_output=True, text=True,
                          timeout=timeout)
    out = json.loads(proc.stdout.strip().splitlines()[-1]) if proc.stdout.strip() else None
    return proc, out, time.monotonic() - start


class ChildProcess:
    """A helper process of the test, started in its own session and stopped by its own id."""

    def read_line(self, timeout=60.0):
        """The next line of the process's output, or '' when none came within ``timeout`` s."""
        import select
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        return self.proc.stdout.readline() if ready else ''

    def __init__(self, argv, env=None):
        self.proc = subprocess.Popen(
            argv, env=env or os.environ.copy(), stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, start_new_session=True)

    def stop(self, timeout=10.0):
        """Send SIGINT, wait, then SIGKILL; return the process output."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=timeout)
        return self.proc.stdout.read() if self.proc.stdout else ''


class DriveClient:
    """The test's side of the driver interface (sim_node or can_driver), spun by one executor."""

    def __init__(self, context):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from dsbeam_msgs.msg import ArmState, DriveEmergency, DriveStatus, RackCommand
        from dsbeam_msgs.srv import Command, InjectFault, LoadScene
        self.node = rclpy.create_node('sim_tester', context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        from nav_msgs.msg import Path
        from visualization_msgs.msg import MarkerArray
        self.joints, self.status, self.state, self.paths, self.markers = [], [], [], [], []
        self.node.create_subscription(Path, 'sim_node/backbone', self.paths.append, 10)
        self.node.create_subscription(MarkerArray, 'sim_node/markers', self.markers.append, 10)
        self.node.create_subscription(JointState, 'joint_states', self.joints.append, 50)
        self.node.create_subscription(DriveStatus, 'drive_status', self.status.append, 50)
        self.node.create_subscription(ArmState, 'sim_node/arm_state', self.state.append, 50)
        self.emcy = []
        self.node.create_subscription(DriveEmergency, 'can_driver/emcy', self.emcy.append, 50)
        self.inject = self.node.create_client(InjectFault, 'can_driver/inject_fault')
        self.InjectFault = InjectFault
        self.command_pub = self.node.create_publisher(RackCommand, 'rack_command', 10)
        self.clients = {name: self.node.create_client(Command, 'drive/' + name)
                        for name in ('enable', 'disable', 'stop', 'recover', 'home')}
        self.load_scene = self.node.create_client(LoadScene, 'sim_node/load_scene')
        self.RackCommand, self.LoadScene = RackCommand, LoadScene

    def spin_for(self, seconds):
        """Spin for ``seconds`` of awake time."""
        spin_for(self.executor, seconds, step=0.01)

    def call(self, client, request, timeout=10.0):
        """Call a service and return its response (asserts on timeout)."""
        response = call_service(self.executor, client, request, timeout)
        assert response is not None, 'no response from %s' % client.srv_name
        return response

    def command(self, name):
        """Call drive/NAME (dsbeam_msgs/Command)."""
        from dsbeam_msgs.srv import Command
        return self.call(self.clients[name], Command.Request())

    def send(self, positions, names=RACKS, velocity=()):
        """Publish one rack command."""
        msg = self.RackCommand(name=list(names), position=[float(v) for v in positions],
                               velocity=[float(v) for v in velocity])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.command_pub.publish(msg)

    def repeat(self, positions, seconds, rate=100.0):
        """Publish the same raw rack command at ``rate`` for ``seconds``, spinning in between.

        Returns the ``time.monotonic()`` of the last send: a stall of this process after it
        (under load) must not count as the drives' silence.
        """
        deadline = AwakeDeadline(seconds)
        sent = time.monotonic()
        while not deadline.expired():
            self.send(positions)
            sent = time.monotonic()
            self.spin_for(1.0 / rate)
        return sent

    def stream(self, target, seconds, rate=100.0, speed=0.049):
        """Stream rack commands at ``rate`` for ``seconds``, moving to ``target`` as a source would.

        The path is a straight line in configuration space from the measured racks to the
        configuration nearest ``target`` (each command an exact, consistent rack set), timed so
        that no rack exceeds ``speed`` [m/s], just under the 0.05 m/s limit; then ``target``
        itself. The drives take up a stream only where their racks are and refuse a command far
        ahead of them, and a straight line in rack space can leave the bend limit.
        """
        from dsbeam_control.kinematics import (
            ArmGeometry,
            configuration_from_racks,
            rack_lengths_exact,
        )
        g = ArmGeometry.default()
        target = np.asarray(target, dtype=float)
        if not self.joints:
            return self.repeat(target, seconds, rate)
        command = self.racks()
        x0 = configuration_from_racks(g, command, validate=False).x
        x1 = configuration_from_racks(g, target, validate=False).x
        fraction, last = 0.0, time.monotonic()
        deadline = AwakeDeadline(seconds)
        while not deadline.expired():
            # Advance along the path while no rack moves faster than ``speed``; after a stall
            # of this process by at most STREAM_CATCH_UP of it, as a command source would (the
            # drives refuse a command further ahead of their racks than any tracking lag).
            now = time.monotonic()
            allowed, last = speed * min(now - last, STREAM_CATCH_UP), now
            low, high = fraction, 1.0
            for _ in range(30):          # bisection: the furthest point within the budget
                trial = high if _ == 0 else (low + high) / 2
                q = rack_lengths_exact(g, x0 + trial * (x1 - x0))
                if np.max(np.abs(q - command)) <= allowed:
                    low = trial
                    if _ == 0:
                        break
                else:
                    high = trial
            if low > fraction:
                fraction, command = low, rack_lengths_exact(g, x0 + low * (x1 - x0))
            self.send(target if fraction >= 1.0 else command)
            self.spin_for(1.0 / rate)

    def fresh_state(self, timeout=10.0):
        """The first simulator ArmState stamped after this call.

        Older ones may still wait in the reader's queue (taken only while spinning), so the
        next message taken can predate a scene load or a motion that already answered.
        """
        since = self.node.get_clock().now().nanoseconds

        def fresh():
            return self.state and (self.state[-1].header.stamp.sec * 10**9
                                   + self.state[-1].header.stamp.nanosec) >= since
        self.state.clear()
        assert spin_until(self.executor, fresh, timeout), 'no arm state within %g s' % timeout
        return self.state[-1]

    def racks(self):
        """The last joint_states positions (6,) [m]."""
        return np.array(self.joints[-1].position)
