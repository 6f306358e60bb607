"""Echo peer for the interface round-trip tests: every dsbeam_msgs interface, served by one node.

- message ``T``: subscribes ``dsbeam_test/in/T`` and republishes the received message unchanged on
  ``dsbeam_test/out/T``;
- service ``S``: on ``dsbeam_test/srv/S`` answers ``fill(S.Response(), RESPONSE_SEED)`` whose
  ``success`` says whether the request equalled ``fill(S.Request(), REQUEST_SEED)``;
- action ``A``: on ``dsbeam_test/action/A`` publishes ``fill(A.Feedback(), FEEDBACK_SEED)`` once
  and succeeds with ``fill(A.Result(), RESULT_SEED)``, its ``error_code`` 0 only if the goal
  equalled ``fill(A.Goal(), REQUEST_SEED)``.

Run as a script it starts that node in its own process (``python tests/interface_peer.py``).
"""

import inspect
import os
import sys

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy

import dsbeam_msgs.action
import dsbeam_msgs.msg
import dsbeam_msgs.srv

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ros_fill import fill  # noqa: E402

REQUEST_SEED = 3
FEEDBACK_SEED = 5
RESPONSE_SEED = 7
RESULT_SEED = 9
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


def interfaces(module):
    """Return the interface classes a generated ``dsbeam_msgs`` module defines, by name."""
    return sorted(
        (name, cls) for name, cls in inspect.getmembers(module, inspect.isclass)
        if cls.__module__.startswith(module.__name__) and '_' not in name)


MESSAGES = interfaces(dsbeam_msgs.msg)
SERVICES = interfaces(dsbeam_msgs.srv)
ACTIONS = interfaces(dsbeam_msgs.action)


class InterfacePeer:
    """Attach echo publishers, service servers and action servers for every interface."""

    def __init__(self, node):
        self.entities = []
        for name, cls in MESSAGES:
            pub = node.create_publisher(cls, 'dsbeam_test/out/' + name, QOS)
            self.entities.append(pub)
            self.entities.append(node.create_subscription(
                cls, 'dsbeam_test/in/' + name, pub.publish, QOS))
        for name, cls in SERVICES:
            self.entities.append(node.create_service(
                cls, 'dsbeam_test/srv/' + name, self._service_handler(cls)))
        for name, cls in ACTIONS:
            self.entities.append(ActionServer(
                node, cls, 'dsbeam_test/action/' + name, self._action_handler(cls)))

    @staticmethod
    def _service_handler(cls):
        def handle(request, response):
            fill(response, RESPONSE_SEED)
            response.success = request == fill(cls.Request(), REQUEST_SEED)
            return response
        return handle

    @staticmethod
    def _action_handler(cls):
        def execute(goal_handle):
            goal_handle.publish_feedback(fill(cls.Feedback(), FEEDBACK_SEED))
            goal_handle.succeed()
            result = fill(cls.Result(), RESULT_SEED)
            matched = goal_handle.request == fill(cls.Goal(), REQUEST_SEED)
            result.error_code = 0 if matched else -1
            return result
        return execute


def main():
    """Run the echo peer until interrupted."""
    rclpy.init()
    node = rclpy.create_node('dsbeam_interface_peer')
    InterfacePeer(node)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
