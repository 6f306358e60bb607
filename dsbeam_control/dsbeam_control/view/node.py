"""viewer: the arm live in Foxglove, over a WebSocket on 127.0.0.1 (foxglove-sdk).

``ros2 run dsbeam_control viewer`` or ``dsbeam view``; then open Foxglove, "Open connection",
``ws://127.0.0.1:8765`` and the layout ``share/dsbeam_control/config/foxglove_layout.json``.

Channels (names in the node's namespace, so two arms' viewers do not mix):

- ``arm_scene`` (foxglove.SceneUpdate, protobuf): backbone, disks, racks, tip frame, the
  mean-angle line and the tip's offset from it, from ``controller/arm_state`` (the estimate;
  ``source:=sim_node`` draws the simulator's truth), and the goal from ``controller/goal``
  (latched), at most ``rate`` times a second;
- ``sim_node/markers`` (visualization_msgs/MarkerArray, CDR with its ``ros2msg`` schema): the
  simulator's markers (obstacles and loads of the scene too) passed through unchanged, the
  bytes a full install's RViz shows.

It prints one JSON line on stdout with the URL once the server listens (``port:=0`` takes a free
port). The server speaks the subprotocol ``foxglove.sdk.v1``.
"""

import json

import foxglove
import numpy as np
from foxglove.channels import SceneUpdateChannel
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor
from rclpy.qos import DurabilityPolicy, QoSProfile
from visualization_msgs.msg import MarkerArray

from dsbeam_msgs.msg import ArmState

from ..kinematics import ArmGeometry, GeometryError
from ..kinematics.so3 import matrix_from_quaternion
from ..node_tools import GuardedNode, float_range, run_node
from ..recording.types import definition
from .scene import ArmScene, ArmView

SOURCES = ('controller', 'sim_node')


def arm_view(msg, goal=None):
    """An :class:`ArmView` of an ArmState message (and a goal PoseStamped, if any)."""
    c, p, q = msg.configuration, msg.tip_pose.position, msg.tip_pose.orientation
    rotation = matrix_from_quaternion(q.x, q.y, q.z, q.w)
    line = msg.mean_angle_line
    target = None
    if goal is not None:
        g, o = goal.pose.position, goal.pose.orientation
        target = (np.array([g.x, g.y, g.z]), matrix_from_quaternion(o.x, o.y, o.z, o.w)[:, 2])
    return ArmView(x=np.array([c.length, *c.a, *c.b], dtype=float),
                   tip_position=np.array([p.x, p.y, p.z]), tip_rotation=rotation,
                   mean_angle_line=np.array([line.x, line.y, line.z]),
                   stamp_ns=msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec,
                   goal=target)


class ViewNode(GuardedNode):
    """Arm states in, Foxglove scenes out; the simulator's markers passed through."""

    def __init__(self):
        super().__init__('viewer')
        self.declare_parameter('port', 8765, ParameterDescriptor(
            description='WebSocket port on 127.0.0.1 (0: any free one)', read_only=True,
            integer_range=[IntegerRange(from_value=0, to_value=65535, step=1)]))
        self.declare_parameter('rate', 30.0, float_range(1.0, 60.0, 'scene updates [Hz]',
                                                         read_only=True))
        self.declare_parameter('source', 'controller', ParameterDescriptor(
            description='whose arm_state to draw: controller (estimate) | sim_node (truth)',
            read_only=True))
        self.declare_parameter('geometry_file', '', ParameterDescriptor(
            description='arm geometry YAML; empty: the embedded default arm', read_only=True))
        source = self.get_parameter('source').value
        if source not in SOURCES:
            raise SystemExit('viewer: parameter source = %r refused: one of %s' % (
                source, ', '.join(SOURCES)))
        try:
            path = self.get_parameter('geometry_file').value
            self.scene = ArmScene(ArmGeometry.load(path) if path else ArmGeometry.default())
        except GeometryError as exc:
            raise SystemExit('viewer: %s' % exc) from None
        prefix = self.get_namespace().rstrip('/') + '/'
        try:
            self.server = foxglove.start_server(name='dsbeam ' + prefix, host='127.0.0.1',
                                                port=self.get_parameter('port').value)
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own classes for a port
            raise SystemExit('viewer: cannot serve on 127.0.0.1:%d: %s' % (
                self.get_parameter('port').value, exc)) from None
        self.scene_channel = SceneUpdateChannel(prefix + 'arm_scene')
        text, _ = definition('visualization_msgs/msg/MarkerArray')
        self.marker_channel = foxglove.Channel(
            prefix + 'sim_node/markers', message_encoding='cdr', schema=foxglove.Schema(
                name='visualization_msgs/msg/MarkerArray', encoding='ros2msg',
                data=text.encode('utf-8')))
        self._latest, self._drawn, self._goal = None, None, None
        self.scenes = 0
        self.create_subscription(ArmState, source + '/arm_state', self._on_state, 10)
        self.create_subscription(PoseStamped, 'controller/goal', self._on_goal, QoSProfile(
            depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.create_subscription(MarkerArray, 'sim_node/markers', self._on_markers, 10,
                                 raw=True)
        self.create_timer(1.0 / self.get_parameter('rate').value, self._draw)
        print(json.dumps({'view': 'ws://127.0.0.1:%d' % self.server.port,
                          'protocol': 'foxglove.sdk.v1', 'scene': prefix + 'arm_scene',
                          'markers': prefix + 'sim_node/markers'}), flush=True)

    def _on_state(self, msg):
        self._latest = msg

    def _on_goal(self, msg):
        self._goal = msg

    def _on_markers(self, data):
        if self.marker_channel.has_sinks():
            self.marker_channel.log(data, log_time=self.get_clock().now().nanoseconds)

    def _draw(self):
        msg = self._latest
        if msg is None or msg is self._drawn or not self.scene_channel.has_sinks():
            return                        # nothing new, or nobody looks: no work
        self._drawn = msg
        self.scene_channel.log(self.scene.update(arm_view(msg, self._goal)),
                               log_time=self.get_clock().now().nanoseconds)
        self.scenes += 1

    def destroy_node(self):
        """Stop the WebSocket server before the node goes."""
        self.server.stop()
        return super().destroy_node()


def main(args=None):
    """Entry point of ``ros2 run dsbeam_control viewer``."""
    run_node(ViewNode, args=args)


if __name__ == '__main__':
    main()
