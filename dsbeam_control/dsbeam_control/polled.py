"""Subscriptions whose messages a node's own fixed-rate loop takes, never the executor.

At 250 Hz an rclpy executor turn costs far more than the callback it runs: every
``spin_once`` rebuilds its wait set from every entity of the node (services, parameter
services, timers, QoS event handlers) and waits on it again (``doc/performance.md`` has the
profile). The high-rate streams (``joint_states`` for the controller, ``rack_command`` for the
simulated drives) are therefore read where they are used: the control cycle takes what arrived
since the last cycle, in order, straight from the subscription (as ``rclpy.wait_for_message``
does), and the executor only wakes for the lower-rate work and the requests.

The subscription stays an ordinary one of the node (the graph names the node as its reader;
remapping and namespaces apply as to any other), without QoS event handlers: with Fast DDS an
event of a reader is waited on through the reader's own status condition, so the executor would
wake for every message it does not take (measured: 2,700 empty executor turns a second). A
writer with incompatible QoS is thus not warned about on these topics; the node still says that
nothing arrives (the controller's FEEDBACK_LOST, the drives' watchdog).

The 250 Hz streams are read best effort (``reliable=False``), their writers stay reliable: a
reliable reader acknowledges what it gets, so Fast DDS's event thread woke in both processes
about once per message (heartbeats, the acknowledgement's delay) and the writer's receive
thread once more for each acknowledgement (``doc/performance.md``). A control stream wants its
newest sample, not a resent old one: a sample lost on the way is followed by the next one a
period later (the drives' step guard allows for the time between the stamps, the watchdog
and FEEDBACK_LOST still see a silent source). A best-effort reader matches a reliable writer,
and the writers still serve reliable readers (a recorder, ``ros2 topic echo``) as before.
"""

from rclpy.callback_groups import CallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy


class PolledGroup(CallbackGroup):
    """A callback group whose entities the executor never waits on nor runs."""

    def can_execute(self, entity):
        """Never: the entity's owner takes its messages."""
        return False

    def beginning_execution(self, entity):
        """Never begins (see can_execute)."""
        return False

    def ending_execution(self, entity):
        """Nothing to end (see can_execute)."""


def _never_called(*_):
    raise RuntimeError('a polled subscription is taken by its loop, not by the executor')


class PolledSubscription:
    """A subscription of ``node`` read by :meth:`take`, from the thread of the node's loop.

    Parameters
    ----------
    node : rclpy.node.Node
        The node that owns the subscription.
    msg_type : type
        The message type.
    topic : str
        The topic name (relative names resolve as for any subscription of ``node``).
    depth : int
        The reader's history (KEEP_LAST): at most this many messages wait between two takes,
        and one take returns at most this many, so a flood costs a bounded time.
    raw : bool
        Take the serialized bytes instead of a message.
    reliable : bool
        A reliable reader (the default), or a best-effort one for a stream whose next sample
        supersedes a lost one (see the module's notes).
    """

    def __init__(self, node, msg_type, topic, depth, raw=False, reliable=True):
        if isinstance(depth, bool) or not (isinstance(depth, int) and depth >= 1):
            raise ValueError('a polled subscription needs a history depth >= 1, got %r'
                             % (depth,))
        if not isinstance(reliable, bool):
            raise ValueError('reliable must be True or False, got %r' % (reliable,))
        self.depth = depth
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                         reliability=ReliabilityPolicy.RELIABLE if reliable
                         else ReliabilityPolicy.BEST_EFFORT)
        self.subscription = node.create_subscription(
            msg_type, topic, _never_called, qos, raw=raw, callback_group=PolledGroup(),
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        self._handle = self.subscription.handle
        self._type, self._raw = msg_type, raw

    def take(self, on_message):
        """Call ``on_message(msg, info)`` for each message waiting, oldest first; their count.

        ``info`` is rclpy's message info (a dict: the writer's ``publication_sequence_number``,
        source and reception times). At most ``depth`` messages per call.
        """
        handle, count = self._handle, 0
        with handle:
            while count < self.depth:
                taken = handle.take_message(self._type, self._raw)
                if taken is None:
                    break
                on_message(taken[0], taken[1])
                count += 1
        return count
