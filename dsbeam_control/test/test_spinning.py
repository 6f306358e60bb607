"""Awake-time deadlines: a stall of the process is not spent time; silence is."""

import time

import pytest
from dsbeam_control.spinning import (
    PERIOD,
    STALL,
    AwakeDeadline,
    StallWatch,
    process_stall_watch,
    spin_until,
)


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def advance(clock, watch, seconds, stalled_at=None):
    """Let ``seconds`` pass with the watch ticking every PERIOD; one stall of ``stalled_at``."""
    end = clock.now + seconds
    while clock.now < end - 1e-12:
        clock.now += PERIOD
        watch.tick()
    if stalled_at is not None:
        clock.now += stalled_at


@pytest.fixture
def one_second():
    """A fake clock, a watch on it and a deadline of 1 s."""
    clock = FakeClock()
    watch = StallWatch(clock)
    return clock, watch, AwakeDeadline(1.0, watch)


def test_without_a_stall_it_is_a_wall_clock_deadline(one_second):
    clock, watch, deadline = one_second
    advance(clock, watch, 0.95)
    assert not deadline.expired()
    advance(clock, watch, 0.1)
    assert deadline.expired()


def test_a_stall_pushes_the_deadline_back_even_before_the_watch_wakes(one_second):
    clock, watch, deadline = one_second
    advance(clock, watch, 0.5, stalled_at=2.2)      # the whole machine stalled (recorded: 2.2 s)
    # Polled before the watch's thread woke up from the stall: the pending stall counts.
    assert deadline.remaining() == pytest.approx(0.5, abs=PERIOD + 1e-9)
    clock.now += PERIOD
    watch.tick()
    assert deadline.remaining() == pytest.approx(0.5 - PERIOD, abs=PERIOD + 1e-9)
    advance(clock, watch, 0.5)
    assert deadline.expired()


def test_late_wake_ups_below_the_stall_threshold_are_time_spent(one_second):
    clock, watch, deadline = one_second
    for _ in range(10):
        clock.now += PERIOD + 0.9 * STALL         # a busy process, not a stalled one
        watch.tick()
    assert deadline.expired() and watch.stalled() == 0.0


@pytest.mark.parametrize('bad', [-1.0, float('nan'), 'soon'])
def test_a_bad_budget_is_refused(bad):
    with pytest.raises((ValueError, TypeError)):
        AwakeDeadline(bad, StallWatch(FakeClock()))


class SilentPeer:
    """An executor whose spin_once lets time pass and brings nothing."""

    def __init__(self, clock, watch):
        self.clock, self.watch, self.spins = clock, watch, 0

    def spin_once(self, timeout_sec):
        advance(self.clock, self.watch, timeout_sec)
        self.spins += 1


def test_spin_until_a_silent_peer_times_out_on_time():
    clock = FakeClock()
    watch = StallWatch(clock)
    peer = SilentPeer(clock, watch)
    assert not spin_until(peer, lambda: False, 0.5, step=PERIOD, watch=watch)
    assert peer.spins == pytest.approx(0.5 / PERIOD, abs=1)
    assert spin_until(peer, lambda: True, 0.0, watch=watch)


def test_the_process_has_one_watch_and_its_thread_ticks():
    watch = process_stall_watch()
    assert watch is process_stall_watch()
    before = watch.now()
    deadline = time.monotonic() + 10.0
    while watch.last_tick <= before and time.monotonic() < deadline:
        time.sleep(PERIOD)
    assert watch.last_tick > before
    assert AwakeDeadline(0.0).expired()
