"""Waiting on ROS callbacks with deadlines counted in awake time (no rclpy import).

On a loaded machine a process can get no CPU at all for a while: beside two busy loops on two
cores, whole-machine stalls of 1.3 to 2.2 s were recorded here, every process of the stack
frozen at once. A wall-clock deadline that expires inside such a stall judges the scheduler,
not the peer, which was frozen too. An :class:`AwakeDeadline` is a wall-clock deadline pushed
back by the time this process was stalled meanwhile, as a :class:`StallWatch` (a thread that
wakes every ``PERIOD``) measures it; a peer that runs but stays silent still times out on time.

Used by the CLI, the tests, the benchmarks' clients and the controller's action; there
:func:`final_answer` decides among the answers of a request that was sent again.
"""

import threading
import time

from .error_codes import ErrorCode

PERIOD = 0.05     # [s] how often the watch wakes
STALL = 0.1       # [s] a wake-up later than this (beyond PERIOD) is a stall of the process


class StallWatch:
    """The total time [s] this process was stalled, measured by waking every ``PERIOD``.

    ``start()`` runs :meth:`tick` from a daemon thread; tests call it by hand with a clock of
    their own.
    """

    def __init__(self, clock=time.monotonic):
        self._clock = clock
        self._last = clock()
        self._stalled = 0.0

    def now(self):
        """The watch's clock [s]."""
        return self._clock()

    @property
    def last_tick(self):
        """The watch's clock [s] at its last tick."""
        return self._last

    def tick(self):
        """Account the time since the last tick (the thread's wake-up)."""
        now = self._clock()
        late = now - self._last - PERIOD
        if late > STALL:
            self._stalled += late
        self._last = now

    def stalled(self):
        """Seconds stalled so far, including a stall the thread has not woken up from yet."""
        pending = self._clock() - self._last - PERIOD
        return self._stalled + (pending if pending > STALL else 0.0)

    def start(self):
        """Tick from a daemon thread (it ends with the process)."""
        def run():
            while True:
                time.sleep(PERIOD)
                self.tick()
        threading.Thread(target=run, name='stall_watch', daemon=True).start()
        return self


_WATCH = None
_WATCH_LOCK = threading.Lock()


def process_stall_watch():
    """The StallWatch of this process, started on first use.

    Process-wide on purpose, and the module's only such state: a stall is the whole process's
    (every thread is frozen alike), so one watch serves every wait in it. It only observes the
    clock (a daemon thread waking every PERIOD); nothing else in the process changes by it.
    """
    global _WATCH   # noqa: PLW0603 - one watch per process: stalls are the process's
    with _WATCH_LOCK:
        if _WATCH is None:
            _WATCH = StallWatch().start()
        return _WATCH


class AwakeDeadline:
    """``seconds`` from now, not counting the time this process is stalled meanwhile.

    Parameters
    ----------
    seconds : float
        The budget [s]; not negative.
    watch : StallWatch, optional
        Where stalls are measured (the process's watch); its clock is the deadline's clock.
    """

    def __init__(self, seconds, watch=None):
        seconds = float(seconds)
        if not seconds >= 0:
            raise ValueError('a deadline needs a budget >= 0 s, got %r' % seconds)
        self._watch = watch or process_stall_watch()
        self._end = self._watch.now() + seconds
        self._stalled_at_start = self._watch.stalled()

    def remaining(self):
        """Seconds left (negative once passed)."""
        pushed_back = self._watch.stalled() - self._stalled_at_start
        return self._end + pushed_back - self._watch.now()

    def expired(self):
        """Whether the deadline has passed."""
        return self.remaining() <= 0.0


def spin_until(executor, predicate, timeout, step=0.02, on_wait=None, watch=None):
    """Spin ``executor`` until ``predicate()`` holds or ``timeout`` s of awake time pass.

    Returns whether the predicate held; ``on_wait()`` runs before each spin.
    """
    deadline = AwakeDeadline(timeout, watch)
    while not predicate():
        if deadline.expired():
            return False
        if on_wait is not None:
            on_wait()
        executor.spin_once(timeout_sec=step)
    return True


def spin_for(executor, seconds, step=0.005):
    """Spin ``executor`` for ``seconds`` of awake time."""
    spin_until(executor, lambda: False, seconds, step)


def final_answer(futures):
    """The answer of a request sent as several copies (``futures``, in sending order), or None.

    The first copy answered wins, unless it was preempted by a later copy of itself (a goal
    that took longer than the resend period to plan is replaced by its own resend): then the
    later copy's answer is the one, once it came.
    """
    for k, future in enumerate(futures):
        if not future.done():
            continue
        answer = future.result()
        if getattr(answer, 'error_code', None) == ErrorCode.PREEMPTED and k + 1 < len(futures):
            continue
        return answer
    return None


def call_with_resend(executor, client, request, timeout, resend):
    """Call a service, sending the request again every ``resend`` s until ``timeout``.

    Right after discovery a response can be lost (the server answers before it matched the
    client's response reader; seen on a loaded 2-core machine), so an unanswered request is
    sent again. Only for requests that may run twice (idempotent, or a goal that replaces
    itself). Returns ``(response or None, whether the service was ready)``.
    """
    deadline = AwakeDeadline(timeout)
    if not spin_until(executor, client.service_is_ready, timeout):
        return None, False
    futures = []
    while not deadline.expired():
        futures.append(client.call_async(request))
        if spin_until(executor, lambda: final_answer(futures) is not None,
                      min(resend, max(deadline.remaining(), 0.0))):
            return final_answer(futures), True     # the first, unless its resend preempted it
    return None, True
