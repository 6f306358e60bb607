"""What a recording lost, per topic: counted, never guessed, written into the bag.

A recorder cannot prevent every loss: a publisher keeps its last N messages (KEEP_LAST, the
right choice for a control stream, which must not wait for a slow reader), so a recorder that
is not scheduled for longer than that (SIGSTOP, a loaded machine) misses what the publisher's
history overwrote meanwhile. Two independent counts tell it:

- the middleware's *message lost* event of the subscription (Fast DDS counts every sample it
  knows it will never deliver), and
- gaps in the publication sequence numbers of a topic with one publisher (a sequence number
  counts every message that writer published): they also catch what the subscription's own
  history dropped, and they give the time range of each hole, between the source times (when
  the publisher wrote them, from the message info) of the messages on either side: a recorder
  that resumes receives what the sockets held in a burst, so receive times would squeeze the
  hole to nothing.

A topic's loss is the larger of the two. With more than one publisher on a topic the sequence
numbers of the writers interleave (the message info does not say which writer sent it), so
only the middleware's count is used there.
"""

MAX_HOLES = 100     # per topic, in the bag's metadata: the first ones (the count is complete)


class TopicLosses:
    """The losses of one recorded topic.

    ``single_publisher()`` is asked (a graph query) only when a sequence gap is seen, so the
    hot path is two integer comparisons per message.
    """

    __slots__ = ('holes', 'middleware', 'gap_total', '_last_sequence', '_last_stamp',
                 '_single_publisher', 'interleaved')

    def __init__(self, single_publisher):
        self.holes = []               # [(after [ns], before [ns], messages missing)], source time
        self.middleware = 0           # total_count of the message-lost event
        self.gap_total = 0            # messages missing by the sequence numbers
        self.interleaved = False      # seen more than one writer: sequence gaps not counted
        self._last_sequence = None
        self._last_stamp = None
        self._single_publisher = single_publisher

    def on_message(self, sequence, stamp):
        """Note a message with publication ``sequence`` (None: unknown) sent at ``stamp`` [ns]."""
        last = self._last_sequence
        self._last_sequence, previous_stamp, self._last_stamp = sequence, self._last_stamp, stamp
        if sequence is None or last is None or sequence == last + 1 or self.interleaved:
            return
        if sequence <= last:
            return          # a restarted writer numbers from 1 again: a new baseline
        if not self._single_publisher():
            # The numbers of two writers interleave: a jump is the other one's, not a loss.
            self.interleaved = True
            return
        missing = sequence - last - 1
        self.gap_total += missing
        if len(self.holes) < MAX_HOLES:
            self.holes.append((previous_stamp, stamp, missing))

    def on_lost_event(self, total_count):
        """Note the message-lost event's running total for this subscription."""
        self.middleware = max(self.middleware, int(total_count))

    @property
    def lost(self):
        """Messages this topic lost (the larger of the two counts)."""
        return max(self.middleware, self.gap_total)

    def report(self):
        """A JSON-able dict: lost, the two counts, the holes (times in ns)."""
        return {'lost': self.lost, 'middleware_reported': self.middleware,
                'sequence_gaps': self.gap_total,
                'holes': [{'after_ns': a, 'before_ns': b, 'missing': m}
                          for a, b, m in self.holes],
                'holes_listed_in_full': len(self.holes) < MAX_HOLES,
                'sequence_numbers_used': not self.interleaved}


def losses_report(losses):
    """{topic: report} of the topics that lost something, from {topic: TopicLosses}."""
    return {topic: entry.report() for topic, entry in sorted(losses.items()) if entry.lost}
