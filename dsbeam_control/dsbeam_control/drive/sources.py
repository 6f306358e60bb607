"""Telling one source of a topic from two, by the publishers' own sequence numbers (no ROS).

Every DDS writer numbers what it publishes (``publication_sequence_number`` in rclpy's message
info), one by one. Messages of one writer arrive in that order; a number that does not increase
means another writer (a second controller or simulator on the same topic, or a restarted one).
While that happened within ``window`` seconds, the topic has more than one live source.
"""

import math


class SourceMonitor:
    """The liveness of a second source on one topic.

    Parameters
    ----------
    window : float
        How long [s] after the last sign of a second writer the conflict lasts.
    """

    def __init__(self, window=0.5):
        if not (math.isfinite(window) and window > 0):
            raise ValueError('window must be a positive number of seconds, got %r' % (window,))
        self.window = float(window)
        self.last_sequence = None
        self.last_conflict = -math.inf
        self.conflicts = 0

    def observe(self, sequence, now):
        """A message with the writer's ``sequence`` number arrived at ``now`` [s]."""
        if sequence is None:
            return False
        second = self.last_sequence is not None and sequence <= self.last_sequence
        if second:
            self.last_conflict = now
            self.conflicts += 1
        self.last_sequence = sequence
        return second

    def live(self, now):
        """Whether a second source was seen within the window."""
        return now - self.last_conflict <= self.window


def sequence_of(info):
    """The publication sequence number in rclpy's message info (a dict), or None."""
    if not isinstance(info, dict):
        return None
    value = info.get('publication_sequence_number')
    return value if isinstance(value, int) and value > 0 else None


TWO_COMMAND_SOURCES = ('two command sources publish on rack_command at once (a second '
                       'controller?): not following until one stops')


class CommandInbox:
    """The newest rack command a drive has received, and whether it may follow it.

    A drive's subscription puts every command in (noting its writer's sequence number); the
    drive's cycle takes the newest one out. While two writers interleave (SourceMonitor) the
    drive follows neither: :meth:`take` then hands back the reason instead of the command.
    """

    def __init__(self, clock, window=0.5):
        self.sources = SourceMonitor(window)
        self._clock = clock
        self._pending = None

    def put(self, msg, info):
        """Note a command received with rclpy's message ``info``; the newest one wins."""
        self.sources.observe(sequence_of(info), self._clock())
        self._pending = msg

    def take(self):
        """(the newest command or None, None) or (None, why it is refused); empties the inbox."""
        msg, self._pending = self._pending, None
        if msg is not None and self.sources.live(self._clock()):
            return None, TWO_COMMAND_SOURCES
        return msg, None
