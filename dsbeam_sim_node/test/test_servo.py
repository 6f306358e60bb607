"""Servo model: limits, lag, quantisation, backlash and seeded noise."""

import numpy as np
import pytest
from dsbeam_sim_node.servo import ServoBank, ServoParameters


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
