"""The ROS-free controller core: drive gating, re-anchoring, bounded goals, Ruckig failures."""

import os

import numpy as np
import pytest
from dsbeam_control.controller.core import (
    DRIVE_DISABLED,
    DRIVE_ENABLED,
    DRIVE_FAULT,
    DRIVE_HOLDING,
    ControllerCore,
    GoalBounds,
    Limits,
    Mode,
)
from dsbeam_control.kinematics import ArmGeometry, rack_lengths_exact
from hypothesis import given, settings
from hypothesis import strategies as st

G = ArmGeometry.default()
START = rack_lengths_exact(G, [0.2, 0, 0, 0, 0])


def core(drive=DRIVE_HOLDING, tripped=False):
    c = ControllerCore(G, 250.0, Limits(0.05, 0.5, 10.0))
    if drive is not None:
        c.on_drive_status(drive, tripped, 'status', 0.0)
    c.on_feedback(START, 0.0)
    return c


def run(c, seconds, t0=0.0, racks=None):
    """Step the core, feeding back its own command (an ideal drive) unless ``racks``."""
    t, out = t0, []
    while t < t0 + seconds:
        t += c.dt
        c.on_drive_status(*c.drive_status[:3], t) if c.drive_status else None
        command = c.step(t)
        c.on_feedback(command[0] if racks is None else racks, t)
        out.append(command[0].copy())
    return t, np.array(out)


@pytest.mark.parametrize('state, tripped, code, words', [
    (None, False, -4, 'no drive status yet'),
    (DRIVE_DISABLED, False, -4, 'call enable'),
    (DRIVE_FAULT, False, -5, 'call recover'),
    (DRIVE_HOLDING, True, -4, 'watchdog'),
])
def test_goals_are_refused_at_once_when_the_drives_cannot_follow(state, tripped, code, words):
    c = core(state, tripped)
    for outcome in (c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0),
                    c.move_to_tip([0.0, 0.0, 0.3], [0, 0, 1], now=0.0)):
        assert not outcome.success and outcome.error_code == code and words in outcome.message
    assert c.mode == Mode.DRIVES_OFF and c.goal is None


def test_stale_drive_status_refuses_and_a_fresh_one_allows():
    c = core(DRIVE_ENABLED)
    assert not c.move_to_configuration([0.3, 0, 0, 0, 0], now=5.0).success   # 5 s old
    c.on_drive_status(DRIVE_ENABLED, False, '', 5.0)
    assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=5.0).success


def test_while_not_ready_the_command_follows_the_measurement_and_resumes_there():
    c = core(DRIVE_ENABLED)
    assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0).success
    t, _ = run(c, 0.5)
    c.on_drive_status(DRIVE_DISABLED, False, 'disabled', t)
    moved = rack_lengths_exact(G, [0.24, 0, 0, 0, 0])     # the racks were moved meanwhile
    t, commands = run(c, 0.2, t, racks=moved)
    assert c.mode == Mode.DRIVES_OFF and 'aborted' in c.abort_reason
    np.testing.assert_array_equal(commands[-1], moved)     # no stale set-point
    c.on_drive_status(DRIVE_HOLDING, False, 'enabled', t)
    q, v, _ = c.step(t + c.dt)
    np.testing.assert_array_equal(q, moved)
    assert c.mode == Mode.HOLDING and not np.any(v)


@pytest.mark.parametrize('kwargs, words', [
    ({'duration': 9000.0}, 'duration must be in'),
    ({'duration': -1.0}, 'duration must be in'),
    ({'duration': float('nan')}, 'duration must be in'),
    ({'speed_scaling': 1e-4}, 'speed scaling must be in'),
    ({'speed_scaling': 2.0}, 'speed scaling must be in'),
    ({'speed_scaling': float('inf')}, 'speed scaling must be in'),
])
def test_absurd_timings_are_bounded_by_stated_parameters(kwargs, words):
    c = core()
    outcome = c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0, **kwargs)
    assert not outcome.success and outcome.error_code == -1 and words in outcome.message
    assert c.mode == Mode.HOLDING
    wider = ControllerCore(G, 250.0, Limits(0.05, 0.5, 10.0), bounds=GoalBounds(10000.0, 1e-4))
    wider.on_drive_status(DRIVE_HOLDING, False, '', 0.0)
    wider.on_feedback(START, 0.0)
    outcome = wider.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0, **kwargs)
    if kwargs in ({'duration': 9000.0}, {'speed_scaling': 1e-4}):
        # Past the default bounds, real Ruckig fails (error -101, a code its Python enum does
        # not know): an answer, not an exception, and nothing moves.
        assert not outcome.success and 'Ruckig' in outcome.message, outcome
        assert wider.mode == Mode.HOLDING


@settings(max_examples=int(os.environ.get('DSBEAM_FUZZ_EXAMPLES', '150')), deadline=None,
          derandomize=True)
@given(duration=st.floats(allow_nan=True, allow_infinity=True),
       scaling=st.floats(allow_nan=True, allow_infinity=True))
def test_any_timing_is_answered_never_raised(duration, scaling):
    c = core()
    outcome = c.move_to_configuration([0.3, 0, 0, 0, 0], scaling, duration, now=0.0)
    assert outcome.success or outcome.message
    if outcome.success:
        assert 0 < outcome.duration <= c.bounds.max_duration * (1 + 1e-9)


def test_follow_segments_use_the_cores_planning_limits():
    c = core()
    assert c.planning_limits(1.0) == pytest.approx((0.05 * 0.97, 0.5 * 0.9, 10.0 * 0.7))
    c.strategy = 'rack'
    assert c.planning_limits(0.5) == pytest.approx((0.025, 0.25, 5.0))


@pytest.mark.parametrize('slack', [0.0, 0.5])
def test_a_trajectory_timed_by_the_core_is_not_refused_mid_way(slack):
    # The reported case: 0.2 m to 0.3 m, whose plan needs 2.24 s at the planning limits (a
    # pre-check without the margins said 2.153 s). Slots just under the need are refused
    # before motion; a trajectory that passes runs every segment without a refusal.
    from dsbeam_control.controller.trajectory import (
        check_waypoint_times,
        segment_durations,
        segment_minimum_times,
    )
    c = core(DRIVE_ENABLED)
    waypoints = [np.array([0.3, 0, 0, 0, 0]), np.array([0.25, 0, 3.0, 0, 0])]
    need = segment_minimum_times(c, waypoints, 1.0)
    assert need[0] == pytest.approx(2.24, abs=0.01)
    short = [need[0] - slack - 0.01, need[0] + need[1] + 1.0]
    refused = segment_durations(c, waypoints, short, 1.0, slack)
    assert not refused.success and 'waypoint 0 needs' in refused.message
    times = [need[0] - slack / 2, need[0] + need[1] + 0.3]
    assert check_waypoint_times(times, c.bounds.max_duration) is None
    durations = segment_durations(c, waypoints, times, 1.0, slack)
    assert durations[0] == pytest.approx(need[0]) and durations[1] >= need[1]
    t = 0.0
    for x, duration in zip(waypoints, durations, strict=True):
        outcome = c.move_to_configuration(x, 1.0, duration, now=t)
        assert outcome.success, outcome.message
        t, _ = run(c, duration + 0.1, t)
        assert c.mode == Mode.HOLDING and c.abort_reason == ''
    np.testing.assert_allclose(c.command_position, rack_lengths_exact(G, waypoints[-1]),
                               atol=1e-9)


@pytest.mark.parametrize('times', [[1.0, 1.0], [0.0, 1.0], [1.0, float('nan')], [2.0, 1.0],
                                   [1.0, 1e9]])
def test_waypoint_times_must_increase_from_zero_within_the_bound(times):
    from dsbeam_control.controller.trajectory import check_waypoint_times
    refused = check_waypoint_times(times, 600.0)
    assert not refused.success and 'increase strictly' in refused.message


def test_tracking_is_judged_on_fresh_feedback_only():
    """A pause in the feedback is not a tracking error; a stalled rack that reports is."""
    from dsbeam_control.controller.core import TRACKING_GRACE
    c = ControllerCore(G, 250.0, Limits(0.05, 0.5, 10.0), tracking_tolerance=2e-3,
                       feedback_timeout=1.0)
    c.on_drive_status(DRIVE_ENABLED, False, '', 0.0)
    c.on_feedback(START, 0.0)
    assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0).success
    t, _ = run(c, 0.5)                         # moving at speed, ideal feedback
    held = c.command_position.copy()
    # 0.4 s without feedback (the drive's process starved): the command runs 20 mm ahead of
    # the last measurement, and nothing is judged on it.
    for _ in range(100):
        t += c.dt
        c.on_drive_status(DRIVE_ENABLED, False, '', t)
        c.step(t)
    assert np.max(np.abs(c.command_position - held)) > 0.01
    assert c.mode == Mode.MOVING and c.abort_reason == ''
    # Fresh measurements of a rack that did not move: aborted once they span the grace.
    aborted_at = None
    while aborted_at is None and t < 10.0:
        t += c.dt
        c.on_drive_status(DRIVE_ENABLED, False, '', t)
        c.step(t)
        c.on_feedback(held, t)
        if 'tracking error' in c.abort_reason:
            aborted_at = t
    assert aborted_at is not None and c.mode == Mode.STOPPING
    assert aborted_at - 0.9 >= TRACKING_GRACE - 2 * c.dt          # not on the first sample


def test_a_late_cycle_judges_no_timeout_and_the_next_one_does():
    """The controller's own stall is not lost feedback; feedback still missing after it is."""
    c = ControllerCore(G, 250.0, Limits(0.05, 0.5, 10.0), feedback_timeout=0.25)
    c.on_drive_status(DRIVE_ENABLED, False, '', 0.0)
    c.on_feedback(START, 0.0)
    assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0).success
    t, _ = run(c, 0.2)
    t += 0.6                                   # this process did not run for 0.6 s
    c.step(t)                                  # the feedback of those 0.6 s is still queued
    assert c.mode == Mode.MOVING
    c.on_feedback(c.command_position, t)       # ... and taken: all is well
    c.on_drive_status(DRIVE_ENABLED, False, '', t)
    t += c.dt
    c.step(t)
    assert c.mode == Mode.MOVING
    t += 0.6                                   # late again, and then no feedback came
    c.step(t)
    c.on_drive_status(DRIVE_ENABLED, False, '', t)
    t += c.dt
    c.step(t)
    assert c.mode == Mode.FEEDBACK_LOST and 'no joint_states' in c.message


@pytest.mark.parametrize('end', [[G.length_max + 0.02, 2.0, 0.0, 1.0, 0.0],    # too long
                                 [0.15, 0.0, 40.0, 0.0, 60.0]])               # bent too far
def test_the_path_check_refuses_at_the_first_sample_outside_the_arm(end):
    # Samples along a line of configurations from inside the arm to beyond a limit, as rack
    # sets: the check names the time of the first one outside (each estimated from the two
    # before, extrapolated) and passes the part inside.
    from dsbeam_control.controller.core import path_problem
    from dsbeam_control.kinematics.configuration import configuration_problem
    from dsbeam_control.kinematics.racks import exact_lengths
    start, end = np.array([0.2, 1.0, 0.0, 0.0, 0.0]), np.array(end)
    times = np.linspace(0.0, 2.3, 24)
    xs = start + (times / times[-1])[:, None] * (end - start)
    samples = np.array([exact_lengths(G, x) for x in xs])
    first = next(k for k, x in enumerate(xs) if configuration_problem(G, x))
    assert 0 < first < len(xs) - 1
    answer = path_problem(G, samples, times, start)
    assert answer.startswith('leaves the arm at t = %.3g s: ' % times[first]), answer
    assert path_problem(G, samples[:first], times[:first], start) == ''


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_a_motion_takes_its_planned_time_whatever_rate_the_loop_achieves(seed):
    """Cycles at 0.5 to 2.5 periods (a loop that achieves less than its rate): on time."""
    rng = np.random.default_rng(seed)
    c = core(DRIVE_ENABLED)
    outcome = c.move_to_configuration([0.3, 0.0, 3.0, 0.0, 0.0], now=0.0)
    assert outcome.success
    t, longest = 0.0, 0.0
    while c.mode == Mode.MOVING and t < 3 * outcome.duration:
        period = rng.uniform(0.5, 2.5) * c.dt
        longest = max(longest, period)
        t += period
        c.on_drive_status(DRIVE_ENABLED, False, '', t)
        q, _, _ = c.step(t)
        c.on_feedback(q, t)
    assert c.mode == Mode.HOLDING
    # Finished on the first cycle at or after the planned end: within one (long) period of it.
    assert outcome.duration <= t < outcome.duration + longest
    np.testing.assert_allclose(c.command_position, outcome.rack_target, atol=1e-12)


def test_after_a_stall_the_set_point_advances_at_most_three_periods():
    """A 0.5 s stall of the loop slows the motion; the set-point never leaps to the drives."""
    from dsbeam_control.controller.core import MAX_ADVANCE_PERIODS
    c = core(DRIVE_ENABLED)
    assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0).success
    t, _ = run(c, 1.0)                          # at speed: 0.05 m/s on the longest rack
    before = c.command_position.copy()
    t += 0.5
    c.on_drive_status(DRIVE_ENABLED, False, '', t)
    q, _, _ = c.step(t)
    step = np.max(np.abs(q - before))
    assert 0.05 * c.dt < step <= 0.05 * MAX_ADVANCE_PERIODS * c.dt * (1 + 1e-9)
    assert c.mode == Mode.MOVING


@pytest.mark.parametrize('refused_goal', [
    dict(x=[0.15, 0.0, 0.0, 0.0, 0.0], duration=0.05),          # faster than the limits allow
    dict(x=[0.06, -12.0, 5.0, 200.0, -100.0]),                   # a path out of the arm
])
def test_a_goal_refused_while_moving_does_not_redirect_the_motion(refused_goal):
    c = core(DRIVE_ENABLED)
    first = c.move_to_configuration([0.33, 10.0, -8.0, -30.0, 20.0], now=0.0)
    assert first.success
    t, _ = run(c, 3.0)
    outcome = c.move_to_configuration(refused_goal['x'], duration=refused_goal.get(
        'duration', 0.0), now=t)
    assert not outcome.success, outcome
    t, _ = run(c, first.duration + 0.5, t)
    assert c.mode == Mode.HOLDING
    np.testing.assert_allclose(c.command_position, first.rack_target, atol=1e-12)


def test_a_plan_checked_elsewhere_starts_as_planned_or_again_from_the_new_state():
    """Prepare / path_problem / start: the node checks the path in its worker meanwhile."""
    from dsbeam_control.controller.core import path_problem
    c = core(DRIVE_ENABLED)
    plan = c.prepare([0.3, 0.0, 3.0, 0.0, 0.0], now=0.0)
    outcome = c.start(plan, path_problem(G, plan.samples, plan.times, plan.guess))
    assert outcome.success and outcome.duration == plan.duration_planned
    t, _ = run(c, 0.3)
    plan = c.prepare([0.25, 0.0, -3.0, 0.0, 0.0], now=t)
    t, _ = run(c, 0.1, t)                      # the motion went on while the worker checked
    outcome = c.start(plan, '')
    assert outcome.success and outcome.duration != plan.duration_planned   # planned again
    t, _ = run(c, outcome.duration + 0.5, t)
    np.testing.assert_allclose(c.command_position, outcome.rack_target, atol=1e-12)
    refused = c.start(c.prepare([0.2, 0, 0, 0, 0], now=t), 'leaves the arm at t = 1 s: ...')
    assert not refused.success and refused.error_code == -2 and 'leaves the arm' in (
        refused.message)
    assert c.mode == Mode.HOLDING


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_every_command_step_is_within_the_velocity_limit_of_its_own_time(seed):
    """Each command moves a rack at most the velocity limit times the time since the last.

    Irregular cycles (late ones of 3 periods, then short ones) through a preemption.
    """
    rng = np.random.default_rng(seed)
    c = core(DRIVE_ENABLED)
    assert c.move_to_configuration([0.3, 0.0, 0.0, 0.0, 0.0], now=0.0).success
    t, last = 0.0, c.command_position.copy()
    worst = 0.0
    for k in range(800):
        dt = c.dt * (3.1 if rng.random() < 0.2 else rng.uniform(0.05, 1.0))
        t += dt
        c.on_drive_status(DRIVE_ENABLED, False, '', t)
        q, _, _ = c.step(t)
        c.on_feedback(q, t)
        worst = max(worst, float(np.max(np.abs(q - last))) / (0.05 * dt))
        last = q.copy()
        if k == 100:
            assert c.move_to_configuration([0.15, 0.0, 5.0, 0.0, 0.0], now=t).success
    assert c.mode == Mode.HOLDING
    assert worst <= 1.001, worst


def test_two_sources_stop_the_motion_hold_the_command_and_refuse_goals():
    c = core(DRIVE_HOLDING)
    assert c.move_to_configuration([0.25, 0, 0, 0, 0], now=0.0).success
    t, _ = run(c, 0.5)
    assert c.mode == Mode.MOVING
    c.source_conflict = 'two sources publish on /joint_states (/a, /b)'
    commanded = c.step(t + c.dt)[0].copy()
    assert c.mode == Mode.SOURCE_CONFLICT and c.goal is None and 'motion aborted' in (
        c.abort_reason)
    for k in range(2, 30):                          # held, whatever the feedback says
        c.on_feedback(START, t + k * c.dt)
        q, v, a = c.step(t + k * c.dt)
        np.testing.assert_array_equal(q, commanded)
        assert not np.any(v) and not np.any(a)
    outcome = c.move_to_configuration([0.22, 0, 0, 0, 0], now=t + 1.0)
    assert not outcome.success and '/a, /b' in outcome.message
    c.source_conflict = None                         # one source again: start from it
    c.on_drive_status(DRIVE_HOLDING, False, 'status', t + 1.0)
    c.step(t + 1.0)
    c.on_feedback(commanded, t + 1.01)
    assert c.mode == Mode.HOLDING
    assert c.move_to_configuration([0.22, 0, 0, 0, 0], now=t + 1.02).success


def test_late_cycles_slow_a_motion_by_the_time_they_lose_and_it_is_counted():
    from dsbeam_control.controller.core import MAX_ADVANCE_PERIODS
    on_time, late = core(DRIVE_ENABLED), core(DRIVE_ENABLED)
    for c in (on_time, late):
        assert c.move_to_configuration([0.3, 0, 0, 0, 0], now=0.0).success
    _, stream = run(on_time, 1.0)
    # The late loop runs one cycle in every ten periods: each advances by 3 periods at most.
    t, every = 0.0, 10 * late.dt
    while t < 1.0:
        t += every
        late.on_drive_status(*late.drive_status[:3], t)
        command = late.step(t)
        late.on_feedback(command[0], t)
    assert on_time.motion_time_lost == 0.0
    cycles = round(1.0 / every)
    lost = cycles * (every - MAX_ADVANCE_PERIODS * late.dt)
    assert abs(late.motion_time_lost - lost) < 1e-9 + every, (late.motion_time_lost, lost)
    # It got as far as 0.3 s of the plan takes, not 1 s: slowed, not jumped.
    advanced = late.command_position[0] - START[0]
    assert advanced < stream[-1, 0] - START[0]
    assert late.mode == Mode.MOVING
    assert late.move_to_configuration([0.2, 0, 0, 0, 0], now=t).success
    assert late.motion_time_lost == 0.0                  # counted per motion


def test_the_recent_loop_rate_and_its_warning():
    from dsbeam_control.controller.timing import CycleStats, slow_loop_warning
    stats = CycleStats(0.004, capacity=1000)
    t = 0.0
    for _ in range(2000):                  # 8 s on time, the ring wrapped twice
        t += 0.004
        stats.tick(t)
    assert abs(stats.recent_rate() - 250.0) < 1e-6
    for _ in range(100):                   # then 1 s at half the rate
        t += 0.008
        stats.tick(t)
    assert abs(stats.recent_rate(seconds=0.4) - 125.0) < 1e-6
    assert slow_loop_warning(250.0, 250.0) == '' == slow_loop_warning(201.0, 250.0)
    assert slow_loop_warning(0.0, 250.0) == ''           # no cycles yet: nothing to say
    warning = slow_loop_warning(125.0, 250.0)
    assert '125 Hz of its 250 Hz (50 %)' in warning and 'slow' in warning
    assert CycleStats(0.004).recent_rate() == 0.0
