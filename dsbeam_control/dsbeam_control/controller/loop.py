"""A fixed-rate loop on a thread of its own, woken at absolute deadlines (no rclpy import).

The controller's default way to run its cycle (``loop:=thread``; ``loop:=timer`` runs it from an
rclpy timer): the executor thread keeps the callbacks, this thread only runs the cycle. Deadlines
are absolute (start + k periods), so a late wake-up does not shift the ones after it; a cycle
that falls more than one period behind starts the schedule again from now instead of running
the missed cycles back to back (the trajectory advances by the time that passed either way).
"""

import contextlib
import os
import sys
import threading
import time

import numpy as np

MAX_PRIORITY = 99     # the highest SCHED_FIFO priority on Linux

# [s] The interpreter's switch interval beside a loop thread. A thread that wants the GIL waits
# this long before it asks the holder to let go (Python's default: 5 ms); the loop thread wakes
# at its deadline and then waits for the executor thread's Python work. Chosen in trial runs
# at 500 Hz under SCHED_FIFO (5 ms, 0.1 ms, 50 us: the loop's period p99 fell with each step;
# the controller benchmark measures the result); the cost is a hand-over every 50 us, only
# while two threads want the lock.
SWITCH_INTERVAL = 5e-5


def share_interpreter_lock_promptly():
    """Shorten the process's switch interval to SWITCH_INTERVAL (never lengthen it)."""
    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))


def checked_priority(priority):
    """``priority`` as an int in 0 (off) to MAX_PRIORITY, else ValueError naming it."""
    if not 0 <= int(priority) <= MAX_PRIORITY:
        raise ValueError('a real-time priority is 0 (off) to %d, got %r' % (MAX_PRIORITY,
                                                                           priority))
    return int(priority)


def set_realtime_priority(priority):
    """Put the calling thread under SCHED_FIFO at ``priority`` (1 to 99); 0 leaves it as is.

    Returns '' when done (or not asked), else why not (the thread keeps its scheduling): a
    process without the right (CAP_SYS_NICE, ``ulimit -r``) runs on, only less punctual.
    """
    priority = checked_priority(priority)
    if priority == 0:
        return ''
    if not hasattr(os, 'sched_setscheduler'):
        return 'SCHED_FIFO is not available on this system'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return 'SCHED_FIFO priority %d refused: %s' % (priority, exc.strerror or exc)
    return ''


class StopSignal:
    """threading.Event's set / is_set / wait, for a loop that waits on it every period.

    ``Event.wait`` builds a condition and a lock at every call; here a wait is one acquire of
    a lock held until :meth:`set` (measured: a quarter less CPU per wake-up of a 250 Hz loop).
    """

    def __init__(self):
        self._held = threading.Lock()
        self._held.acquire()
        self._setting = threading.Lock()
        self._set = False

    def set(self):
        """Wake every wait, now and later."""
        with self._setting:
            if not self._set:
                self._set = True
                self._held.release()

    def is_set(self):
        """Whether :meth:`set` was called."""
        return self._set

    def wait(self, timeout):
        """Wait up to ``timeout`` s for :meth:`set`; whether it was called."""
        if self._held.acquire(True, max(0.0, timeout)):
            self._held.release()      # released for good: later waits return at once
            return True
        return self._set


class DeadlineLoop:
    """Run ``cycle()`` every ``period`` seconds on a daemon thread.

    Parameters
    ----------
    period : float
        The cycle period [s], > 0.
    cycle : callable
        Called with no argument once per period. An exception it raises goes to ``on_error``
        and the loop goes on (the next cycle is the caller's safe state to restore).
    name : str
        The thread's name.
    on_error : callable, optional
        ``on_error(exc)``; without it an exception ends the loop.
    lock : threading.Lock or RLock, optional
        Held while ``cycle()`` runs (the state it shares with other threads).
    priority : int
        SCHED_FIFO priority of the thread (1 to 99), 0: the process's own scheduling. Whether
        it was granted is in ``priority_refused`` ('' when granted) once the loop runs.
    clock : callable
        The monotonic clock [s] the deadlines are counted on.
    capacity : int
        How many cycles the lateness and lock-wait rings keep.
    after : callable, optional
        Called with no argument after each cycle, outside ``lock`` (errors as the cycle's):
        lower-rate work that wants the same wake-up (a :class:`PeriodicTasks`) instead of a
        thread of its own, which would wake once more and contend for the interpreter lock
        with the loop whenever their work overlaps.
    """

    def __init__(self, period, cycle, name='control_loop', on_error=None, lock=None,
                 priority=0, clock=time.monotonic, capacity=30000, after=None):
        period = float(period)
        if not period > 0.0:
            raise ValueError('a loop period must be > 0 s, got %r' % period)
        self.period = period
        self._cycle = cycle
        self._after = after
        self._lock = lock if lock is not None else contextlib.nullcontext()
        # Per cycle, in preallocated rings: how late the thread ran after its deadline (the
        # scheduler and the interpreter lock), and how long it then waited for ``lock``.
        self.late = np.zeros(capacity)
        self.lock_wait = np.zeros(capacity)
        self.cycles = 0
        self.priority = checked_priority(priority)
        self.priority_refused = None    # set by the thread when it starts
        self._started = threading.Event()
        self._on_error = on_error
        self._clock = clock
        self._stop = StopSignal()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.restarts = 0       # times the schedule fell more than a period behind

    def start(self, timeout=1.0):
        """Start the thread (waiting up to ``timeout`` s for it to run); returns self."""
        self._thread.start()
        self._started.wait(timeout)
        return self

    def stop(self, timeout=1.0):
        """Ask the loop to end and wait up to ``timeout`` s for it; returns whether it ended."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    @property
    def scheduling(self):
        """How the thread is scheduled: 'SCHED_FIFO <priority>', or 'normal' and why."""
        if self.priority and not self.priority_refused:
            return 'SCHED_FIFO %d' % self.priority
        return 'normal' + (' (%s)' % self.priority_refused if self.priority_refused else '')

    @property
    def running(self):
        """Whether the thread is running."""
        return self._thread.is_alive()

    def profile(self):
        """Dict of the recorded cycles: lateness and lock wait p50, p99, max [s]."""
        n = min(self.cycles, len(self.late))
        out = {}
        for name, values in (('late', self.late[:n]), ('lock_wait', self.lock_wait[:n])):
            p50, p99 = np.percentile(values, (50, 99)) if n else (0.0, 0.0)
            out.update({name + '_p50_s': float(p50), name + '_p99_s': float(p99),
                        name + '_max_s': float(values.max()) if n else 0.0})
        return out

    def _run(self):
        self.priority_refused = set_realtime_priority(self.priority)
        self._started.set()
        clock, late, lock_wait = self._clock, self.late, self.lock_wait
        deadline = clock()
        while True:
            deadline += self.period
            delay = deadline - clock()
            if delay > 0.0:
                if self._stop.wait(delay):
                    return
            elif self._stop.is_set():
                return
            woke = clock()
            k = self.cycles % len(late)
            late[k] = woke - deadline
            if woke - deadline > self.period:
                self.restarts += 1
                deadline = woke
            try:
                with self._lock:
                    lock_wait[k] = clock() - woke
                    self._cycle()
            except Exception as exc:  # noqa: BLE001 - the loop's boundary: report, go on
                self._report(exc)
            self.cycles += 1
            if self._after is not None:
                try:
                    self._after()
                except Exception as exc:  # noqa: BLE001 - as the cycle's
                    self._report(exc)

    def _report(self, exc):
        if self._on_error is None:
            raise exc
        self._on_error(exc)


class PeriodicTasks:
    """Several tasks of their own periods, run as one cycle of a loop at the shortest period.

    For the lower-rate work of a node (its state, status and visuals) on a thread of its own:
    one wake-up serves them all, and none of them waits on the executor. Calling the object
    runs every task that is due; a task that fell behind (a stall) runs once and then keeps
    its period from then on, without catching up.

    Parameters
    ----------
    tasks : sequence of (period [s], callable)
    clock : callable
        The monotonic clock [s].
    """

    def __init__(self, tasks, clock=time.monotonic):
        tasks = [(float(period), fn) for period, fn in tasks]
        if not tasks or not all(period > 0.0 for period, _ in tasks):
            raise ValueError('periodic tasks need periods > 0 s, got %r'
                             % ([p for p, _ in tasks],))
        self._tasks = tasks
        self._clock = clock
        self.period = min(period for period, _ in tasks)
        # A task is due when its time has come to within a tenth of the loop's period (the
        # loop wakes a little late or early; a task at the loop's own period must not skip).
        self._slack = 0.1 * self.period
        now = clock()
        self._due = [now] * len(tasks)

    def __call__(self):
        """Run every task that is due now."""
        now = self._clock()
        for k, (period, fn) in enumerate(self._tasks):
            if now + self._slack >= self._due[k]:
                self._due[k] = max(self._due[k] + period, now + period - self._slack)
                fn()


class OnDemand:
    """Run ``job()`` on a daemon thread of its own, once per :meth:`request` made while idle.

    For work a loop wants done now and then but cannot wait for (a model evaluation that takes
    milliseconds to seconds): :meth:`request` never blocks; a request while the job still runs
    is dropped (``busy`` says so), so the newest state is taken when the job next runs. The
    thread sleeps until asked; it is started by the first request.

    Parameters
    ----------
    job : callable
        Called with no argument.
    name : str
        The thread's name.
    on_error : callable
        ``on_error(exc)`` for an exception of ``job``; the thread goes on.
    """

    def __init__(self, job, name, on_error):
        self._job, self._on_error = job, on_error
        self._wake = threading.Event()
        self._stopped = False
        self.busy = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def request(self):
        """Have the job run now, unless it is running; whether it was started."""
        if self.busy or self._stopped:
            return False
        self.busy = True
        if not self._thread.is_alive():
            self._thread.start()
        self._wake.set()
        return True

    def stop(self, timeout=1.0):
        """End the thread after the job it runs (waiting up to ``timeout`` s); whether it ended."""
        self._stopped = True
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self):
        while True:
            if not self._wake.wait(1.0):      # a second at a time: stopped is seen then too
                if self._stopped:
                    return
                continue
            self._wake.clear()
            if self._stopped:
                return
            try:
                self._job()
            except Exception as exc:  # noqa: BLE001 - the thread's boundary: report, go on
                self._on_error(exc)
            finally:
                self.busy = False
