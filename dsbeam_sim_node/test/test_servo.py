"""Servo model: limits, lag, quantisation, backlash and seeded noise."""

import numpy as np
import pytest
from dsbeam_sim_node.servo import RealTimeSteps, ServoBank, ServoParameters


def test_tracks_a_step_within_the_velocity_and_acceleration_limits():
    bank = ServoBank(ServoParameters(max_velocity=0.05, max_acceleration=0.5, lag=0.01),
                     np.zeros(6))
    bank.command(np.full(6, 0.01))
    velocities = []
    for _ in range(1000):
        bank.step(0.002)
        velocities.append(bank.velocity.copy())
    velocities = np.array(velocities)
    assert np.max(np.abs(velocities)) <= 0.05 + 1e-12
    assert np.max(np.abs(np.diff(velocities, axis=0))) <= 0.5 * 0.002 + 1e-12
    np.testing.assert_allclose(bank.rack, 0.01, atol=1e-6)


def test_quantisation_backlash_and_seeded_noise():
    step = 7.67e-6
    bank = ServoBank(ServoParameters(0.05, 0.5, lag=0.0, encoder_step=step), np.full(6, 0.1))
    measured = bank.measured()
    np.testing.assert_allclose(measured / step, np.round(measured / step), atol=1e-6)
    backlash = ServoBank(ServoParameters(0.05, 0.5, lag=0.0, backlash=1e-4), np.zeros(6))
    backlash.command(np.full(6, 4e-5))      # inside the dead band: the rack stays
    for _ in range(200):
        backlash.step(0.002)
    np.testing.assert_allclose(backlash.rack, 0.0, atol=1e-12)
    backlash.command(np.full(6, 1e-3))      # beyond it: the rack lags by half the band
    for _ in range(500):
        backlash.step(0.002)
    # To a tenth of an encoder count (the discrete braking settles within 2e-7 m).
    np.testing.assert_allclose(backlash.rack, 1e-3 - 5e-5, atol=7.67e-7)
    a = ServoBank(ServoParameters(0.05, 0.5, noise=1e-6, seed=3), np.zeros(6)).measured()
    b = ServoBank(ServoParameters(0.05, 0.5, noise=1e-6, seed=3), np.zeros(6)).measured()
    np.testing.assert_array_equal(a, b)
    assert np.std(a) > 0


def test_hold_keeps_the_position():
    bank = ServoBank(ServoParameters(0.05, 0.5), np.zeros(6))
    bank.command(np.full(6, 0.01))
    for _ in range(50):
        bank.step(0.002)
    bank.hold()
    bank.velocity[:] = 0.0
    here = bank.rack.copy()
    for _ in range(50):
        bank.step(0.002)
    np.testing.assert_allclose(bank.rack, here, atol=1e-12)


@pytest.mark.parametrize('kwargs', [{'max_velocity': 0}, {'max_acceleration': -1},
                                    {'lag': -0.1}, {'noise': float('nan')}])
def test_bad_parameters(kwargs):
    params = {'max_velocity': 0.05, 'max_acceleration': 0.5, **kwargs}
    with pytest.raises(ValueError):
        ServoParameters(**params)


def _ramp_command(t):
    """A rack set-point moving at the 0.05 m/s limit from 0.1 m (as planned), and its speed."""
    return np.full(6, 0.1 + 0.05 * t), np.full(6, 0.05)


def test_a_late_simulator_tick_keeps_the_drives_in_real_time():
    """A 0.24 s stall of the simulator's process: the racks end where on-time drives end."""
    dt, params = 0.004, ServoParameters(max_velocity=0.05, max_acceleration=0.5, lag=0.01)
    on_time = ServoBank(params, np.full(6, 0.1))
    late = ServoBank(params, np.full(6, 0.1))
    stalled = ServoBank(params, np.full(6, 0.1))     # no catch-up: the time is lost
    eager = ServoBank(params, np.full(6, 0.1))       # catch-up at once, to the held command
    clock, late_clock = RealTimeSteps(dt, 125), RealTimeSteps(dt, 125)
    ticks = [k * dt for k in range(100)] + [0.64] + [0.64 + k * dt for k in range(1, 100)]
    for t in [k * dt for k in range(260)]:          # every tick, every command on time
        on_time.command(*_ramp_command(t))
        for _ in range(clock.steps(t)):
            on_time.step(dt)
    for i, t in enumerate(ticks):                   # ticks 100..159 missed: one tick at 0.64 s
        # The late tick still holds the command of 0.396 s; the next one has the newest.
        command = _ramp_command(ticks[i - 1] if t == 0.64 else t)
        late.command(*command)
        stalled.command(*command)
        stalled.step(dt)
        eager.command(*command)
        for _ in range(61 if t == 0.64 else 1):
            eager.step(dt)
        for _ in range(late_clock.steps(t)):
            late.step(dt)
    assert ticks[-1] == pytest.approx(259 * dt)
    # At the velocity limit lost time is never made up: the stalled bank ends 60 periods x
    # 0.05 m/s = 12 mm behind; with the owed steps, taken once the newest command is in, the
    # late one ends within a micrometre of the on-time one.
    assert np.all(on_time.rack - stalled.rack > 0.01)
    assert np.all(on_time.rack - eager.rack > 0.005)     # it ran to a stale set-point
    np.testing.assert_allclose(late.rack, on_time.rack, atol=1e-6)
    assert np.max(np.abs(late.velocity)) <= 0.05 + 1e-12


def test_real_time_steps_owe_a_late_tick_to_the_next_and_bound_the_debt():
    steps = RealTimeSteps(0.004, max_owed=10)
    assert [steps.steps(t) for t in (0.0, 0.004, 0.008)] == [1, 1, 1]
    assert steps.steps(0.048) == 1          # 10 periods late: one now, 9 owed
    assert steps.steps(0.052) == 10         # paid with this tick's own step
    assert steps.steps(0.052 + 1.0) == 1    # 250 periods late: the debt stops at 10
    assert steps.steps(1.056) == 11


def test_only_a_stall_is_a_stall_not_a_late_tick():
    """Under sustained load every tick is a little late: the watchdog must still be judged."""
    from dsbeam_sim_node.servo import STALL
    steps = RealTimeSteps(0.004, max_owed=500)
    t = 0.0
    steps.steps(t)
    for _ in range(100):
        t += 0.011                              # every tick almost 3 periods late
        steps.steps(t)
        assert steps.late and not steps.stalled
    t += STALL * 1.5                            # the process stalled
    steps.steps(t)
    assert steps.stalled
    t += 0.004
    steps.steps(t)
    assert not steps.stalled
