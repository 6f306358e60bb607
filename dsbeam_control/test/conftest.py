"""Fixtures of the kinematics tests: the default arm and seeded random configurations."""

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry


@pytest.fixture(scope='session')
def geometry():
    return ArmGeometry.default()


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
