"""Drive-side logic: rack command validation and the state machine with its watchdog."""

import numpy as np
import pytest
from dsbeam_control.drive.commands import (
    CommandError,
    RackCommandValidator,
    validate_rack_command,
)
from dsbeam_control.drive.state import DriveState, DriveStateMachine
from dsbeam_control.error_codes import ErrorCode
from dsbeam_control.kinematics import RACK_NAMES, rack_lengths_exact
from dsbeam_control.kinematics.estimation import consistency_direction
from dsbeam_control.kinematics.racks import rack_jacobian
from hypothesis import given, settings
from hypothesis import strategies as st


def test_valid_command_is_reordered_by_name(geometry):
    q = rack_lengths_exact(geometry, [0.2, 1.0, 2.0, 0, 0])
    names = list(reversed(RACK_NAMES))
    positions, velocities, x = validate_rack_command(geometry, names, q[::-1], [0.01] * 6)
    np.testing.assert_allclose(x, [0.2, 1.0, 2.0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(positions, q)
    np.testing.assert_allclose(velocities, 0.01)


@pytest.mark.parametrize('names,position,velocity,match', [
    (RACK_NAMES[:5], [0.2] * 5, [], 'names must be exactly'),
    (list(RACK_NAMES[:5]) + ['rack_x'], [0.2] * 6, [], 'names must be exactly'),
    (RACK_NAMES, [0.2] * 5, [], 'position needs 6 entries'),
    (RACK_NAMES, [0.2] * 5 + [float('nan')], [], 'finite'),
    (RACK_NAMES, [0.2] * 6, [0.0] * 5, 'velocity needs 6'),
    (RACK_NAMES, [0.6] * 6, [], 'outside'),
    (RACK_NAMES, [0.2, 0.3, 0.1, 0.2, 0.2, 0.2], [], 'bend too strong'),
])
def test_bad_commands(geometry, names, position, velocity, match):
    with pytest.raises(CommandError, match=match):
        validate_rack_command(geometry, names, position, velocity)


def test_velocity_limit(geometry):
    q = rack_lengths_exact(geometry, [0.2, 0, 0, 0, 0])
    with pytest.raises(CommandError, match='exceeds the limit'):
        validate_rack_command(geometry, RACK_NAMES, q, [0.2] * 6)


def test_stream_validator_decides_like_the_one_off_check(geometry, rng):
    # Warm-started from the last accepted command, the check accepts and refuses the same
    # commands as the cold one, including after a refusal and across large jumps.
    from kin_helpers import random_configurations
    # Inconsistency is allowed here up to 5 cm: this test is about the limit decisions.
    validate = RackCommandValidator(geometry, max_inconsistency=0.05)
    xs = random_configurations(geometry, rng, 80, bend=1.0)
    refused = 0
    for k, x in enumerate(xs):
        # Every other rack set is pushed off the arm's set by up to millimetres: some of those
        # leave the limits (bend, length) and must be refused.
        q = rack_lengths_exact(geometry, x) + (rng.normal(0, 3e-3, 6) if k % 2 else 0.0)
        try:
            cold = validate_rack_command(geometry, RACK_NAMES, q, max_inconsistency=0.05)[0]
        except CommandError as exc:
            with pytest.raises(CommandError, match='outside the arm'):
                validate(RACK_NAMES, q)
            assert 'outside the arm' in str(exc)
            refused += 1
            continue
        np.testing.assert_array_equal(validate(RACK_NAMES, q)[0], cold)
    assert 0 < refused < len(xs) // 2


def test_inconsistent_and_absurd_commands_are_refused_for_what_they_are(geometry, rng):
    # A rack set off every consistent one by more than max_inconsistency is no command; one
    # within it (the rack strategy's micrometres, quantisation) is taken. The solve never
    # settles on its warm start: an absurd command after good ones is refused, not "valid".
    validate = RackCommandValidator(geometry)
    q = rack_lengths_exact(geometry, [0.2, 1.0, 0.0, 0.0, 0.0])
    validate(RACK_NAMES, q)
    n = consistency_direction(rack_jacobian(geometry, [0.2, 1.0, 0.0, 0.0, 0.0]))
    validate(RACK_NAMES, q + 0.5e-3 * n)
    with pytest.raises(CommandError, match='from every consistent rack set'):
        validate(RACK_NAMES, q + 3e-3 * n)
    for bad in (1e300, -1e300, 1e3, 0.6):
        for i in range(6):
            wild = q.copy()
            wild[i] = bad
            with pytest.raises(CommandError, match='rack %d position .* outside the range' % i):
                validate(RACK_NAMES, wild)
    for i in range(6):
        near = q.copy()
        near[i] += 0.03     # in range, but no shape has it
        with pytest.raises(CommandError, match='consistent rack set|outside the arm'):
            validate(RACK_NAMES, near)
    assert np.array_equal(validate(RACK_NAMES, q)[0], q)


def test_jump_guards_of_the_drive_state_machine():
    sm = DriveStateMachine(watchdog_timeout=0.1, resume_tolerance=1e-3, max_command_jump=0.02)
    assert sm.enable()[0]
    ok, code, reason = sm.accept_command(0.0, offset=8.5e-3)   # a stale set-point on resume
    assert not ok and code == -2 and 'to resume' in reason and sm.state == DriveState.HOLDING
    assert sm.accept_command(0.0, offset=4e-6)[0] and sm.state == DriveState.ENABLED
    ok, code, reason = sm.accept_command(0.01, offset=0.05)    # far from the racks: refused
    assert not ok and 'to follow' in reason and sm.state == DriveState.ENABLED
    assert sm.accept_command(0.02, offset=0.01)[0]
    assert not sm.accept_command(0.03, offset=float('nan'))[0]
    assert sm.refused_jumps == 3


def test_state_machine_and_watchdog():
    sm = DriveStateMachine(watchdog_timeout=0.1)
    assert sm.state == DriveState.DISABLED
    assert sm.accept_command(0.0)[0] is False
    assert sm.stop()[0] is False
    assert sm.enable()[0] and sm.state == DriveState.HOLDING
    assert sm.accept_command(1.0)[0] and sm.state == DriveState.ENABLED and sm.moving
    assert not sm.check_watchdog(1.05)
    assert sm.check_watchdog(1.2) and sm.state == DriveState.HOLDING and sm.watchdog_tripped
    assert sm.accept_command(1.3)[0] and sm.state == DriveState.ENABLED
    assert not sm.watchdog_tripped
    sm.fault('drive 3 overcurrent')
    assert sm.state == DriveState.FAULT and not sm.moving
    assert sm.enable()[0] is False and 'recover' in sm.enable()[2]
    assert sm.accept_command(2.0)[0] is False
    assert sm.recover()[0] and sm.state == DriveState.DISABLED
    assert sm.enable()[0] and sm.disable()[0] and sm.state == DriveState.DISABLED


def test_the_stream_check_decides_like_the_full_check_along_paths_across_the_limits(
        geometry, rng):
    """Streams out of the arm and back: the stream check decides as the cold full check.

    Smooth command streams run out past the bend limit (and an end of the length range) and
    back, with encoder-sized noise, moving a rack by up to 0.1 mm per command (the rack speed
    limit at 500 Hz); the paths follow each other, so the stream jumps between them. Every
    command is accepted or refused as the cold full check decides, with the same words, and the
    cheap chord steps accept most of the good ones.
    """
    from dsbeam_control.kinematics.racks import ExactRacksFloats
    from kin_helpers import random_configurations
    racks = ExactRacksFloats(geometry)        # also beyond the limits (no check)
    validate = RackCommandValidator(geometry)
    commands = refused = 0
    for k, start in enumerate(random_configurations(geometry, rng, 3, bend=0.8)):
        # Out past the bend limit, and past either end of the length range or at one length.
        outward = start.copy()
        outward[1:] *= 1.3 * geometry.bend_limit / max(1e-9, _peak(geometry, start))
        outward[0] = [start[0] + 0.004, geometry.length_min - 0.004,
                      geometry.length_max + 0.004][k]
        start[0] = [start[0], geometry.length_min + 0.02, geometry.length_max - 0.02][k]
        count = int(np.max(np.abs(racks(outward) - racks(start))) / 1e-4) + 1
        for t in np.concatenate([np.linspace(0, 1, count), np.linspace(1, 0, count)]):
            q = racks(start + t * (outward - start)) + rng.uniform(-0.5, 0.5, 6) * (
                geometry.encoder_step)
            commands += 1
            try:
                cold = validate_rack_command(geometry, RACK_NAMES, q)[0]
            except CommandError as exc:
                refused += 1
                with pytest.raises(CommandError) as caught:
                    validate(RACK_NAMES, q)
                assert str(caught.value).split(':')[0] == str(exc).split(':')[0]
                continue
            np.testing.assert_array_equal(validate(RACK_NAMES, q)[0], cold)
    assert 0.2 * commands < refused < 0.8 * commands
    # Every refusal is the full check's; of the accepted commands, only those near a limit,
    # after a refusal or at a periodic anchor get one.
    assert validate.full_checks - refused < 0.1 * (commands - refused)


def _peak(geometry, x):
    from dsbeam_control.kinematics.configuration import bend_ratio
    return float(bend_ratio(geometry, np.asarray(x)))


def test_the_stream_check_keeps_each_name_order_apart(geometry):
    validate = RackCommandValidator(geometry)
    q = rack_lengths_exact(geometry, [0.2, 1.0, 2.0, 0, 0])
    names = list(RACK_NAMES)
    for _ in range(2):
        np.testing.assert_array_equal(validate(names[::-1], q[::-1])[0], q)
        np.testing.assert_array_equal(validate(names, q)[0], q)
        swapped = [names[1], names[0], *names[2:]]
        np.testing.assert_array_equal(validate(swapped, [q[1], q[0], *q[2:]])[0], q)
    for bad in ([['rack_p0'], *names[1:]], [*names[:5], 7], names[:5]):
        with pytest.raises(CommandError, match='names must be'):
            validate(bad, q[:len(bad)])


def test_the_step_guard_refuses_what_the_rack_limits_do_not_allow():
    from dsbeam_control.drive.state import STEP_FLOOR, STEP_SLACK, StepGuard
    sm = DriveStateMachine(watchdog_timeout=1.0, step_guard=StepGuard(0.05, 0.5))
    q = np.full(6, 0.2)
    assert sm.enable()[0]
    assert sm.accept_command(0.0, 0.0, q, None, 10.0)[0]            # resumes: no guard
    # 4 ms later: at most 0.05 m/s for 4 ms (with slack and a count's floor); 10 mm is not.
    step = 0.05 * 0.004 * (1 + STEP_SLACK) + STEP_FLOOR
    assert sm.accept_command(0.004, 0.0, q + 0.99 * step, None, 10.004)[0]
    ok, code, reason = sm.accept_command(0.008, 0.0, q - 0.01, None, 10.008)
    assert not ok and code == ErrorCode.OUT_OF_LIMITS and 'step' in reason, reason
    assert sm.step_guard.refused == 1
    # With the sender's velocity, acceleration bounds the step too: from rest, 0.5 m/s^2.
    q1 = q + 0.99 * step
    assert sm.accept_command(0.012, 0.0, q1, np.zeros(6), 10.012)[0]
    ok, _, reason = sm.accept_command(0.016, 0.0, q1 + 1e-4, np.zeros(6), 10.016)
    assert not ok and 'allow' in reason
    # Stamps: a burst of queued commands keeps its own time steps; a stamp that goes back is
    # another source.
    assert sm.accept_command(0.0161, 0.0, q1 + 1e-6, np.zeros(6), 10.020)[0]
    ok, _, reason = sm.accept_command(0.02, 0.0, q1, np.zeros(6), 10.018)
    assert not ok and 'not after the previous' in reason
    # A holding drive resumes under the resume tolerance only: the guard starts again.
    assert sm.stop()[0]
    assert sm.accept_command(5.0, 0.0, q1 + 5e-4, None, 20.0)[0]


@settings(max_examples=200, deadline=None)
@given(dt=st.floats(0.0, 0.05), moves=st.lists(st.floats(-2e-3, 2e-3), min_size=6, max_size=6),
       speeds=st.one_of(st.none(), st.lists(st.floats(-0.06, 0.06), min_size=6, max_size=6)))
def test_the_step_guard_refuses_exactly_the_steps_beyond_each_racks_reach(dt, moves, speeds):
    # Each rack's reach over dt: the speed limit, and from the sender's velocity (if it sent
    # one) the acceleration limit too; with slack and a count's floor.
    from dsbeam_control.drive.state import STEP_FLOOR, STEP_SLACK, StepGuard
    vmax, amax = 0.05, 0.5
    guard, q0 = StepGuard(vmax, amax), np.full(6, 0.2)
    v0 = None if speeds is None else np.array(speeds)
    guard.accepted(q0, v0, 0.0, 0.0)
    q = q0 + np.array(moves)
    reason = guard.refusal(q, None, 0.0, dt)
    for j in range(6):
        speed = vmax if v0 is None else abs(v0[j])
        reach = min(vmax * dt, speed * dt + 0.5 * amax * dt ** 2)
        if abs(q[j] - q0[j]) > reach * (1 + STEP_SLACK) + STEP_FLOOR:
            assert reason.startswith('command step') and guard.refused == 1
            break
    else:
        assert reason == '' and guard.refused == 0


def test_the_source_monitor_tells_one_writer_from_two():
    from dsbeam_control.drive.sources import SourceMonitor, sequence_of
    m = SourceMonitor(window=0.5)
    for k in range(1, 50):                        # one writer, gaps allowed (lost messages)
        assert not m.observe(2 * k, 0.01 * k)
    assert not m.live(1.0) and m.conflicts == 0
    assert m.observe(3, 1.0) and m.live(1.2)     # another writer's number interleaves
    assert not m.observe(4, 1.01) and m.live(1.5)
    assert not m.live(1.51)                       # quiet for the window: one source again
    assert sequence_of({'publication_sequence_number': 7}) == 7
    assert sequence_of({'publication_sequence_number': 0}) is None   # unknown: ignored
    assert not m.observe(None, 2.0)
    with pytest.raises(ValueError, match='window'):
        SourceMonitor(window=0.0)
