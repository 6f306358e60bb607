"""recorder: the stack's topics to a rosbag2 bag (MCAP, format 9, zstd), nothing deserialized.

``ros2 run dsbeam_control recorder --ros-args -p bag_path:=DIR`` or ``dsbeam record DIR``.

- Every ``discovery_period`` it looks at the graph and subscribes, with ``raw=True``, to each new
  topic it records: by default every topic in its namespace (``/joint_states``,
  ``/rack_command``, ``/drive_status``, ``/diagnostics``, the arm states and markers, ...) but
  hidden ones and ``/rosout``, as ``ros2 bag record -a`` does, or the ``topics`` given
  (relative names resolve in the namespace, as for any node). The QoS
  offered by the publishers is recorded per topic and the subscription matches it (reliable
  when every publisher is, transient local when every publisher is), keeping up to 10000
  messages per topic while the callback catches up.
- The CDR bytes go to :class:`~dsbeam_control.recording.bag.SplitBagWriter` stamped with the
  receive time (the node's clock), a new MCAP file every ``split_seconds``.
- What it could not prevent losing is counted per topic (recording/losses.py: the
  middleware's message-lost events and gaps in the publication sequence numbers, with the time
  range of each hole) and written into the bag's metadata (``custom_data``): a bag that lost
  messages says ``dsbeam.complete: 'false'`` and what it lacks; ``dsbeam bag info`` shows it.
- On SIGINT or SIGTERM it takes what its subscriptions still hold, then closes the open file
  and writes ``metadata.yaml``; after a SIGKILL,
  ``dsbeam bag repair DIR`` recovers the open file's complete chunks.
- A file that cannot be written (disk full, file size limit) ends the recording at once with
  one line: every closed file stays listed and readable, the open one is kept only if it holds
  complete chunks (``dsbeam bag repair`` recovers them), no empty part is left behind.
"""

import importlib
import json
import sys
import time

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)

from ..node_tools import GuardedNode, float_range, run_node
from .bag import DEFAULT_SPLIT_SECONDS, MIN_SPLIT_SECONDS, BagError, SplitBagWriter
from .losses import TopicLosses, losses_report
from .types import UnknownTypeError

NOT_RECORDED = ('/rosout', '/parameter_events')   # ROS infrastructure, as ros2 bag -a skips
RECORD_DEPTH = 10000   # 10 s of a 1 kHz stream wait while the executor catches up


def message_class(msgtype):
    """The Python class of ``pkg/msg/Name`` (a subscription needs it even for raw bytes)."""
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module('%s.%s' % (package, kind)), name)


def _duration(d):
    return QosTime(sec=int(d.nanoseconds // 10**9), nsec=int(d.nanoseconds % 10**9))


def offered_qos(info):
    """The rosbags Qos of one publisher's endpoint info (what rosbag2 records per topic)."""
    q = info.qos_profile
    return Qos(history=QosHistory(int(q.history)), depth=int(q.depth),
               reliability=QosReliability(int(q.reliability)),
               durability=QosDurability(int(q.durability)), deadline=_duration(q.deadline),
               lifespan=_duration(q.lifespan), liveliness=QosLiveliness(int(q.liveliness)),
               liveliness_lease_duration=_duration(q.liveliness_lease_duration),
               avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def subscription_qos(infos):
    """A QoS that matches every publisher in ``infos`` without dropping what they keep."""
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=RECORD_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


class RecorderNode(GuardedNode):
    """Subscribe raw to the recorded topics as they appear; write every message to the bag."""

    def __init__(self, bag_path='', topics=(), split_seconds=DEFAULT_SPLIT_SECONDS,
                 duration=0.0):
        super().__init__('recorder')
        self.declare_parameter('bag_path', bag_path, ParameterDescriptor(
            description='the bag folder to create (must not exist or be empty)', read_only=True))
        self.declare_parameter('topics', list(topics) or [''], ParameterDescriptor(
            description="topics to record; [''] (default): every topic in the namespace",
            read_only=True))
        self.declare_parameter('split_seconds', float(split_seconds), float_range(
            MIN_SPLIT_SECONDS, 3600.0, 'longest span of one MCAP file [s]', read_only=True))
        self.declare_parameter('discovery_period', 0.5, float_range(
            0.05, 10.0, 'how often new topics are looked for [s]', read_only=True))
        self.declare_parameter('duration', float(duration), float_range(
            0.0, 1e7, 'stop after this long [s]; 0: until SIGINT or SIGTERM', read_only=True))
        path = self.get_parameter('bag_path').value
        if not path:
            raise SystemExit('recorder: parameter bag_path is empty: give the bag folder')
        try:
            self.bag = SplitBagWriter(path, self.get_parameter('split_seconds').value)
        except (BagError, OSError) as exc:
            raise SystemExit('recorder: %s' % exc) from None
        wanted = [t for t in self.get_parameter('topics').value if t]
        self.wanted = {self.resolve_topic_name(t) for t in wanted} or None
        self.prefix = self.get_namespace().rstrip('/') + '/'
        self.counts = {}
        self.losses = {}
        self.skipped = {}
        self.started = time.monotonic()
        self.cpu_started = time.process_time()
        self.duration = self.get_parameter('duration').value
        self.create_timer(self.get_parameter('discovery_period').value, self._discover)
        self._discover()

    def finished(self):
        """Whether the recording's ``duration`` has passed (never when it is 0) or it failed."""
        return (self.bag.failure is not None
                or 0 < self.duration <= time.monotonic() - self.started)

    def _records(self, topic):
        if self.wanted is not None:
            return topic in self.wanted
        # Hidden topics (a token starting with '_': the action's feedback and status) are
        # left out, as ros2 bag record -a leaves them out.
        hidden = any(token.startswith('_') for token in topic.split('/'))
        return topic.startswith(self.prefix) and topic not in NOT_RECORDED and not hidden

    def _discover(self):
        # The losses so far go with the next file's close (a killed recorder's bag has them).
        self.update_bag_losses()
        for topic, types in self.get_topic_names_and_types():
            if topic in self.counts or topic in self.skipped or not self._records(topic):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue                     # only subscribers so far: nothing to record
            msgtype = types[0]
            try:
                self.bag.add_topic(topic, msgtype, [offered_qos(i) for i in infos])
                cls = message_class(msgtype)
            except (UnknownTypeError, ImportError, AttributeError, ValueError) as exc:
                self.skipped[topic] = str(exc)
                self.get_logger().warning('not recording %s: %s' % (topic, exc))
                continue
            self.counts[topic] = 0
            losses = self.losses[topic] = TopicLosses(
                lambda topic=topic: self.count_publishers(topic) <= 1)
            self.create_subscription(
                cls, topic, self._writer_for(topic, losses), subscription_qos(infos), raw=True,
                event_callbacks=SubscriptionEventCallbacks(
                    message_lost=lambda event, losses=losses: losses.on_lost_event(
                        event.total_count)))

    def _writer_for(self, topic, losses):
        clock, write, counts = self.get_clock(), self.bag.write, self.counts

        def on_message(data, info):
            stamp = clock.now().nanoseconds
            losses.on_message(info.get('publication_sequence_number'),
                              info.get('source_timestamp') or stamp)
            if write(topic, stamp, data):
                counts[topic] += 1
        return on_message

    def update_bag_losses(self):
        """Hand the losses so far to the bag's metadata (written at every file's close)."""
        lost = losses_report(self.losses)
        self.bag.custom_data['dsbeam.losses'] = json.dumps(lost, sort_keys=True)
        complete = not lost and self.bag.failure is None and not self.bag.not_written
        self.bag.custom_data['dsbeam.complete'] = 'true' if complete else 'false'
        return lost

    def drain(self, executor, quiet=0.3, limit=10.0):
        """Spin until no message came for ``quiet`` s (at most ``limit`` s).

        At a stop, what the subscriptions still hold goes into the bag too.
        """
        end = time.monotonic() + limit
        last, since = -1, time.monotonic()
        while time.monotonic() < end and time.monotonic() - since < quiet:
            executor.spin_once(timeout_sec=0.02)
            total = sum(self.counts.values())
            if total != last:
                last, since = total, time.monotonic()

    def summary(self, lost):
        """What was recorded: counts per topic, losses, totals, wall and CPU time."""
        wall = time.monotonic() - self.started
        out = {'bag': str(self.bag.path), 'message_count': sum(self.counts.values()),
               'topics': dict(sorted(self.counts.items())), 'skipped': self.skipped,
               'complete': self.bag.custom_data['dsbeam.complete'] == 'true',
               'lost': {t: r['lost'] for t, r in lost.items()},
               'seconds': round(wall, 3),
               'cpu_fraction': round((time.process_time() - self.cpu_started) / max(wall, 1e-9),
                                     4)}
        if self.bag.failure is not None:
            out.update(error=self.bag.failure, not_written=self.bag.not_written)
        return out

    def destroy_node(self):
        """Close the bag (its last file and metadata.yaml) before the node goes."""
        lost = self.update_bag_losses()
        self.bag.close()
        self.final_summary = self.summary(lost)
        print(json.dumps(self.final_summary), file=sys.stderr, flush=True)
        return super().destroy_node()


def record(args=None, **options):
    """Run a recorder node with ``options`` (RecorderNode's) until it is finished or stopped.

    Raises ``SystemExit`` with one line when the bag could not be written to the end.
    """
    nodes = []

    def build():
        nodes.append(RecorderNode(**options))
        return nodes[-1]
    run_node(build, args=args, until=lambda node: node.finished(),
             on_stop=lambda node, executor: node.drain(executor))
    if nodes and nodes[0].bag.failure is not None:
        raise SystemExit('recorder: stopped: %s' % nodes[0].bag.failure)


def main(args=None):
    """Entry point of ``ros2 run dsbeam_control recorder``."""
    record(args)


if __name__ == '__main__':
    main()
