"""Counting a recording's losses from sequence numbers and the middleware's events."""

import hypothesis.strategies as st
from dsbeam_control.recording.losses import MAX_HOLES, TopicLosses, losses_report
from hypothesis import given, settings


@settings(max_examples=200, deadline=None)
@given(st.lists(st.booleans(), min_size=1, max_size=400), st.integers(1, 10**6))
def test_every_dropped_message_between_two_received_is_counted_in_its_hole(kept, first):
    # Messages numbered first.. of one publisher; False: lost on the way.
    losses = TopicLosses(lambda: True)
    received = [first + i for i, k in enumerate(kept) if k]
    for seq in received:
        losses.on_message(seq, seq * 1000)
    inside = (received[-1] - received[0] + 1 - len(received)) if received else 0
    assert losses.gap_total == losses.lost == inside
    assert sum(m for _, _, m in losses.holes) == inside or len(losses.holes) == MAX_HOLES
    for after, before, missing in losses.holes:
        assert before - after == (missing + 1) * 1000      # the stamps around each hole


def test_the_larger_count_wins_and_interleaved_writers_are_not_counted_as_gaps():
    single = TopicLosses(lambda: True)
    for seq in (1, 2, 5):
        single.on_message(seq, seq)
    single.on_lost_event(1)
    assert single.lost == 2 and single.middleware == 1
    single.on_lost_event(7)
    assert single.lost == 7
    two = TopicLosses(lambda: False)          # the graph shows two publishers
    for seq in (1, 500, 2, 501, 3, 502):
        two.on_message(seq, seq)
    assert two.gap_total == 0 and two.interleaved and two.lost == 0
    restarted = TopicLosses(lambda: True)     # a publisher restarted: its numbers start anew
    for seq in (40, 41, 1, 2, 3):
        restarted.on_message(seq, seq)
    assert restarted.lost == 0 and not restarted.interleaved
    unknown = TopicLosses(lambda: True)       # no sequence numbers from the middleware
    for _ in range(3):
        unknown.on_message(None, 0)
    assert unknown.lost == 0
    report = losses_report({'/a': single, '/b': two})
    assert list(report) == ['/a'] and report['/a']['lost'] == 7
    assert report['/a']['holes'] == [{'after_ns': 2, 'before_ns': 5, 'missing': 2}]
