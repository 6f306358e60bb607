"""The controller's deadline loop and the callback lock it shares (no ROS graph)."""

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from dsbeam_control.controller.loop import (
    SWITCH_INTERVAL,
    DeadlineLoop,
    OnDemand,
    PeriodicTasks,
    StopSignal,
    set_realtime_priority,
    share_interpreter_lock_promptly,
)
from dsbeam_control.node_tools import LockedSteps

PERIOD = 0.004


def _run_until(loop, predicate, timeout=30.0):
    """Start ``loop``, wait (awake time is not needed: generous) for ``predicate``, stop."""
    loop.start()
    end = time.monotonic() + timeout
    while not predicate() and time.monotonic() < end:
        time.sleep(0.005)
    assert loop.stop(), 'the loop did not end when asked'
    return predicate()


@pytest.mark.parametrize('period, priority', [(0.0, 0), (-1e-3, 0), (float('nan'), 0),
                                              (1e-3, -1), (1e-3, 100)])
def test_bad_periods_and_priorities_are_refused_by_name(period, priority):
    with pytest.raises(ValueError, match='period|priority'):
        DeadlineLoop(period, lambda: None, priority=priority)


def test_a_late_cycle_starts_the_schedule_again_instead_of_a_burst():
    calls = []

    def cycle():
        calls.append(time.monotonic())
        if len(calls) == 3:
            time.sleep(6 * PERIOD)        # the 4th deadline and the next ones are missed
    loop = DeadlineLoop(PERIOD, cycle)
    assert _run_until(loop, lambda: len(calls) >= 8)
    assert loop.restarts >= 1
    # Late, the 4th cycle runs at once; the 5th is a period after it, not back to back (the
    # missed cycles are not made up). A loaded machine only lengthens these gaps.
    assert calls[4] - calls[3] >= 0.5 * PERIOD
    assert loop.cycles >= 8 and loop.profile()['late_max_s'] >= 5 * PERIOD


def test_a_failing_cycle_is_reported_and_the_loop_goes_on():
    errors, calls = [], []

    def cycle():
        calls.append(None)
        if len(calls) == 2:
            raise RuntimeError('cycle two fails')
    loop = DeadlineLoop(PERIOD, cycle, on_error=errors.append)
    assert _run_until(loop, lambda: len(calls) >= 5)
    assert [str(e) for e in errors] == ['cycle two fails']


def test_without_an_error_handler_a_failing_cycle_ends_the_loop(monkeypatch):
    # The thread's exception goes to threading.excepthook; keep it out of the test log.
    monkeypatch.setattr(threading, 'excepthook', lambda args: None)
    loop = DeadlineLoop(PERIOD, lambda: 1 / 0).start()
    end = time.monotonic() + 30.0
    while loop.running and time.monotonic() < end:
        time.sleep(0.005)
    assert not loop.running


def test_the_cycle_holds_the_lock_and_its_wait_is_recorded():
    lock = threading.Lock()
    held = []

    def cycle():
        held.append(not lock.acquire(blocking=False))   # taken: the loop holds it
    loop = DeadlineLoop(PERIOD, cycle, lock=lock)
    with lock:                        # held here first: the loop's first cycle must wait
        loop.start()
        time.sleep(10 * PERIOD)
    end = time.monotonic() + 30.0
    while len(held) < 5 and time.monotonic() < end:
        time.sleep(0.005)
    assert loop.stop()
    assert held and all(held)
    assert loop.profile()['lock_wait_max_s'] >= 5 * PERIOD


def test_the_after_work_runs_after_each_cycle_outside_the_lock_and_its_errors_are_reported():
    lock, order, errors = threading.Lock(), [], []

    def after():
        order.append(('after', _held(lock)))
        if len(order) == 4:
            raise RuntimeError('after two fails')
    loop = DeadlineLoop(PERIOD, lambda: order.append(('cycle', _held(lock))), lock=lock,
                        on_error=errors.append, after=after)
    assert _run_until(loop, lambda: len(order) >= 10)
    # Cycle and after in turn, the cycle under the lock, the after work without it; a failing
    # after is reported like a failing cycle, and the loop goes on.
    pairs = order[:len(order) // 2 * 2]
    assert pairs == [('cycle', True), ('after', False)] * (len(pairs) // 2)
    assert [str(e) for e in errors] == ['after two fails']


def test_periodic_tasks_run_from_a_faster_loop_keep_their_own_rate():
    # The 50 Hz state run from a 250 Hz loop whose wake-ups are up to a tenth of a period early
    # or late: every fifth cycle, 50 a second, none skipped and none doubled.
    clock, calls = _Clock(), []
    tasks = PeriodicTasks([(0.02, lambda: calls.append(clock.now))], clock)
    rng = np.random.default_rng(7)
    start = clock.now
    for k in range(1000):                 # 4 s
        clock.now = start + 0.004 * k + rng.uniform(-4e-4, 4e-4)
        tasks()
    assert len(calls) == 200
    gaps = np.diff(calls)
    assert gaps.min() > 0.015 and gaps.max() < 0.025


def test_on_demand_work_runs_once_per_request_made_while_idle():
    started, release, errors = [], threading.Event(), []

    def job():
        started.append(time.monotonic())
        release.wait(30.0)
        if len(started) == 2:
            raise ValueError('job two fails')
    work = OnDemand(job, 'worker', errors.append)
    assert not work.busy
    assert work.request() and work.busy
    assert not work.request()          # busy: dropped, not queued
    release.set()
    end = time.monotonic() + 30.0
    while work.busy and time.monotonic() < end:
        time.sleep(0.005)
    assert not work.busy and len(started) == 1
    assert work.request()              # idle again: runs again, and its error is reported
    while (work.busy or not errors) and time.monotonic() < end:
        time.sleep(0.005)
    assert len(started) == 2 and [str(e) for e in errors] == ['job two fails']
    assert work.request()              # the thread went on after the error
    while work.busy and time.monotonic() < end:
        time.sleep(0.005)
    assert len(started) == 3
    assert work.stop() and not work.request()    # stopped: no more runs
    assert len(started) == 3


def test_on_demand_work_that_was_never_asked_stops_at_once():
    work = OnDemand(lambda: None, 'worker', lambda exc: None)
    assert work.stop() and not work.request()


def test_a_loop_stops_from_its_own_cycle():
    loops, answers, errors = [], [], []

    def cycle():
        answers.append(loops[0].stop())     # its own thread: it cannot have ended yet
    loops.append(DeadlineLoop(PERIOD, cycle, on_error=errors.append))
    loops[0].start()
    end = time.monotonic() + 30.0
    while loops[0].running and time.monotonic() < end:
        time.sleep(0.005)
    assert not loops[0].running and loops[0].cycles == 1
    assert answers == [False] and errors == []


def test_the_real_time_priority_is_set_or_refused_with_a_reason():
    assert set_realtime_priority(0) == ''
    own_policy = os.sched_getscheduler(0)
    with pytest.raises(ValueError, match='0 \\(off\\) to 99, got 120'):
        set_realtime_priority(120)
    result = []

    def probe():
        refused = set_realtime_priority(3)
        result.append((refused, os.sched_getscheduler(0)))
    thread = threading.Thread(target=probe)
    thread.start()
    thread.join(10.0)
    refused, policy = result[0]
    if refused:                                   # a process without the right
        assert 'SCHED_FIFO priority 3 refused' in refused and policy == own_policy
    else:
        assert policy == os.SCHED_FIFO
    assert os.sched_getscheduler(0) == own_policy    # only that thread changed


def test_an_unprivileged_process_is_refused_and_told_why():
    # No real-time budget (RLIMIT_RTPRIO 0: a machine may grant users one) and, as root, no
    # privilege: the request must be refused.
    drop = 'os.setgroups([]); os.setgid(65534); os.setuid(65534)' if os.geteuid() == 0 else ''
    code = ('import os, resource\n'
            'from dsbeam_control.controller.loop import set_realtime_priority\n'
            'resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))\n'
            '%s\nprint(repr(set_realtime_priority(10)))' % drop)
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    assert 'SCHED_FIFO priority 10 refused' in out


def _held(lock):
    """Whether a thread holds ``lock`` (asked from another thread: an RLock is reentrant)."""
    free = []

    def probe():
        if lock.acquire(blocking=False):
            lock.release()
            free.append(True)
    thread = threading.Thread(target=probe)
    thread.start()
    thread.join(10.0)
    return not free


class _Step:
    """An awaitable that suspends its coroutine once (as an rclpy Future not yet done)."""

    def __await__(self):
        yield None
        return 'resumed'


def test_a_locked_coroutine_holds_the_lock_only_while_it_runs():
    lock = threading.RLock()
    seen = []

    async def callback():
        seen.append(_held(lock))
        seen.append(await _Step())
        seen.append(_held(lock))
        return 'done'

    async def outer():
        return await LockedSteps(callback(), lock)
    coroutine = outer()
    coroutine.send(None)                          # runs up to the first suspension
    assert seen == [True] and not _held(lock)
    with pytest.raises(StopIteration) as finished:
        coroutine.send(None)
    assert finished.value.value == 'done' and seen == [True, 'resumed', True]
    assert not _held(lock)


def test_an_exception_thrown_into_a_locked_coroutine_reaches_it():
    lock = threading.RLock()

    async def callback():
        try:
            await _Step()
        except KeyError:
            return 'caught'

    async def outer():
        return await LockedSteps(callback(), lock)
    coroutine = outer()
    coroutine.send(None)
    with pytest.raises(StopIteration) as finished:
        coroutine.throw(KeyError('thrown'))
    assert finished.value.value == 'caught' and not _held(lock)


def test_the_loop_says_how_it_is_scheduled():
    normal = DeadlineLoop(PERIOD, lambda: None)
    assert _run_until(normal, lambda: normal.cycles >= 1) and normal.scheduling == 'normal'
    fifo = DeadlineLoop(PERIOD, lambda: None, priority=2)
    assert _run_until(fifo, lambda: fifo.cycles >= 1)
    if fifo.priority_refused:
        assert fifo.scheduling == 'normal (%s)' % fifo.priority_refused
    else:
        assert fifo.scheduling == 'SCHED_FIFO 2'


def test_the_switch_interval_is_shortened_never_lengthened():
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)
        share_interpreter_lock_promptly()
        # Python keeps the interval in whole microseconds, truncated.
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL, abs=1.5e-6)
        sys.setswitchinterval(SWITCH_INTERVAL / 2)
        share_interpreter_lock_promptly()
        assert sys.getswitchinterval() == pytest.approx(SWITCH_INTERVAL / 2, abs=1.5e-6)
    finally:
        sys.setswitchinterval(before)


class _Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_periodic_tasks_run_each_at_its_own_period_from_one_cycle():
    clock, calls = _Clock(), []
    tasks = PeriodicTasks([(0.02, lambda: calls.append('state')),
                           (0.1, lambda: calls.append('status')),
                           (1.0, lambda: calls.append('diagnostics'))], clock)
    assert tasks.period == 0.02
    for _ in range(100):          # 2 s of cycles, each a little early or late
        tasks()
        clock.now += 0.02 + (0.001 if len(calls) % 3 else -0.001)
    assert calls.count('state') == 100
    assert calls.count('status') in (20, 21) and calls.count('diagnostics') in (2, 3)


def test_periodic_tasks_after_a_stall_run_once_then_keep_their_period():
    clock, calls = _Clock(), []
    tasks = PeriodicTasks([(0.02, lambda: calls.append(clock.now))], clock)
    tasks()
    clock.now += 1.0              # a stall of 50 periods: no burst of catch-up runs after it
    for _ in range(5):
        tasks()
        clock.now += 0.02
    assert len(calls) == 6
    assert np.allclose(np.diff(calls[1:]), 0.02)


@pytest.mark.parametrize('tasks', [[], [(0.0, print)], [(-1.0, print)], [(float('nan'), print)]])
def test_periodic_tasks_need_positive_periods(tasks):
    with pytest.raises(ValueError, match='periods > 0'):
        PeriodicTasks(tasks)


def test_stop_signal_wakes_a_wait_at_once_and_every_later_one():
    signal = StopSignal()
    assert not signal.is_set() and not signal.wait(0.01)
    woke = []
    waiter = threading.Thread(target=lambda: woke.append(signal.wait(30.0)))
    waiter.start()
    signal.set()
    signal.set()                    # a second set changes nothing
    waiter.join(timeout=30.0)
    assert woke == [True] and signal.is_set()
    assert signal.wait(30.0) and signal.wait(-1.0)     # at once, for every later wait
