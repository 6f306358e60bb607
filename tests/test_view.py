"""dsbeam view: a real WebSocket client speaking foxglove.sdk.v1 against the running stack.

The client decodes what Foxglove would: the SceneUpdate (protobuf, from the FileDescriptorSet
the server advertises) and the simulator's MarkerArray (CDR, from its ros2msg schema), and
checks the drawn geometry against the controller's arm state.
"""

import base64
import json
import shutil
import struct
import time

import numpy as np
import pytest
from ros_helpers import spin_until
from test_controller import Stack

PROTOCOL = 'foxglove.sdk.v1'


def scene_class(channel):
    """The protobuf class of an advertised protobuf channel (what Foxglove builds from it)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for proto in files.file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))


class FoxgloveClient:
    """On an open WebSocket: subscribe to every advertised channel, collect payloads by topic."""

    def __init__(self, ws, timeout=30.0):
        self.ws = ws
        self.channels = {}
        deadline = time.monotonic() + timeout
        while len(self.channels) < 2 and time.monotonic() < deadline:
            message = self.ws.recv(timeout=timeout)
            if isinstance(message, str):
                body = json.loads(message)
                if body['op'] == 'advertise':
                    self.channels.update({c['topic']: c for c in body['channels']})
        self.by_subscription = dict(enumerate(self.channels.values()))
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
            {'id': i, 'channelId': c['id']} for i, c in self.by_subscription.items()]}))

    def collect(self, topics, timeout=30.0):
        """The latest payload of each of ``topics`` (bytes), receiving until each came once."""
        got = {}
        deadline = time.monotonic() + timeout
        while set(topics) - set(got) and time.monotonic() < deadline:
            message = self.ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(message, bytes) and message[0] == 1:     # MessageData
                _, subscription, _ = struct.unpack_from('<BIQ', message)
                got[self.by_subscription[subscription]['topic']] = message[13:]
        return got


@pytest.mark.ros
def test_the_live_view_draws_the_arm_state_for_a_foxglove_client(ros_context, child_process):
    from rosbags.typesys import Stores, get_typestore
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from dsbeam_msgs.msg import ArmState
    stack = Stack(ros_context)
    try:
        stack.enable()
        answer = stack.move(tip=[0.04, 0.0, 0.22], direction=[0.45, 0.0, 1.0])
        assert answer.success, answer.message
        stack.spin_for(answer.planned_duration + 0.5)
        viewer = child_process([shutil.which('dsbeam'), 'view', '--port', '0'])
        info, deadline = None, time.monotonic() + 60.0  # the URL once the server listens
        while info is None and time.monotonic() < deadline:
            line = viewer.read_line(timeout=max(0.1, deadline - time.monotonic()))
            if line.startswith('{'):                    # (log lines share the pipe)
                info = json.loads(line)
            elif not line and viewer.proc.poll() is not None:
                break
        assert info, 'the viewer printed no URL within 60 s: %s' % viewer.stop()
        assert info['view'].startswith('ws://127.0.0.1:') and info['protocol'] == PROTOCOL
        estimates = []
        stack.node.create_subscription(ArmState, 'controller/arm_state', estimates.append, 10)
        assert spin_until(stack.executor, lambda: estimates, 10.0)
        state = estimates[-1]                          # at rest: every later state is the same
        with connect(info['view'], subprotocols=[PROTOCOL], open_timeout=30) as ws:
            client = FoxgloveClient(ws)
            payloads = client.collect([info['scene'], info['markers']])
            decode = scene_class(client.channels[info['scene']]).FromString
            # The latched goal reaches the viewer once its subscription matched the
            # controller's publisher (discovery): the scenes carry it from then on.
            deadline = time.monotonic() + 30.0
            while (not any(e.id == 'goal' for e in decode(payloads[info['scene']]).entities)
                   and time.monotonic() < deadline):
                payloads.update(client.collect([info['scene']]))
        scene_channel = client.channels[info['scene']]
        assert scene_channel['encoding'] == 'protobuf'
        assert scene_channel['schemaName'] == 'foxglove.SceneUpdate'
        markers_channel = client.channels[info['markers']]
        assert (markers_channel['encoding'], markers_channel['schemaEncoding']) == (
            'cdr', 'ros2msg')
        assert set(payloads) == {info['scene'], info['markers']}, sorted(payloads)

        scene = scene_class(scene_channel).FromString(payloads[info['scene']])
        entities = {e.id: e for e in scene.entities}
        assert {'backbone', 'disks', 'racks', 'tip', 'mean_angle', 'goal'} <= set(entities)
        assert all(e.frame_id == 'dsbeam_base' for e in scene.entities)
        tip = np.array([state.tip_pose.position.x, state.tip_pose.position.y,
                        state.tip_pose.position.z])
        backbone = entities['backbone'].lines[0].points
        end = np.array([backbone[-1].x, backbone[-1].y, backbone[-1].z])
        # The drawn backbone ends at the estimated tip (the same exact_3d model, to 1 um).
        assert np.linalg.norm(end - tip) < 1e-6, (end, tip)
        assert [backbone[0].x, backbone[0].y, backbone[0].z] == [0.0, 0.0, 0.0]
        racks = entities['racks'].lines
        assert len(racks) == 6
        lengths = [sum(np.linalg.norm(np.subtract([b.x, b.y, b.z], [a.x, a.y, a.z]))
                       for a, b in zip(r.points[:-1], r.points[1:], strict=True)) for r in racks]
        # Each drawn rack is as long as the rack is (chords of 40 segments: within 0.1 mm).
        np.testing.assert_allclose(lengths, state.rack_position, atol=1e-4)
        arrows = entities['tip'].arrows
        assert len(arrows) == 3
        for arrow in arrows:
            np.testing.assert_allclose([arrow.pose.position.x, arrow.pose.position.y,
                                        arrow.pose.position.z], tip, atol=1e-12)
        # The goal the controller accepted (latched on controller/goal): the move's tip target.
        goal = entities['goal'].arrows[0].pose.position
        np.testing.assert_allclose([goal.x, goal.y, goal.z], [0.04, 0.0, 0.22], atol=1e-6)
        offset = entities['mean_angle'].lines[1].points
        drawn_offset = np.linalg.norm(np.subtract([offset[1].x, offset[1].y, offset[1].z],
                                                  [offset[0].x, offset[0].y, offset[0].z]))
        assert drawn_offset == pytest.approx(state.tip_line_offset, abs=1e-9)

        store = get_typestore(Stores.ROS2_JAZZY)
        markers = store.deserialize_cdr(payloads[info['markers']],
                                        'visualization_msgs/msg/MarkerArray')
        assert {'backbone', 'disks', 'racks'} <= {m.ns for m in markers.markers}

        # Older Foxglove builds offer only foxglove.websocket.v1: refused at the handshake.
        with pytest.raises(InvalidStatus):
            with connect(info['view'], subprotocols=['foxglove.websocket.v1'], open_timeout=10):
                pass
    finally:
        stack.close()


@pytest.mark.ros
def test_view_refuses_bad_arguments_with_the_reason():
    from ros_helpers import run_cli
    for argv, reason in ((['view', '--port', '70000'], '--port'),
                         (['view', '--rate', 'nan'], '--rate'),
                         (['view', '--rate', '500'], '--rate'),
                         (['view', '--namespace', 'a b'], 'namespace')):
        proc, _, _ = run_cli(*argv, timeout=60)
        assert proc.returncode == 2 and reason in proc.stderr, (argv, proc.stderr)
