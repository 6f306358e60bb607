"""Fixtures of the kinematics tests: the default arm and seeded random configurations."""

import numpy as np
import pytest
from dsbeam_control.kinematics import ArmGeometry


@pytest.fixture(scope='session')
def geometry():
    return ArmGeometry.default()


@pytest.fixture(autouse=True)
def can_switch_interval(request):
    """CAN tests run with can_driver's interpreter switch interval (its parameter's default)."""
    if 'can' not in request.module.__name__:
        yield
        return
    import sys

    from dsbeam_control.can.master import GIL_SWITCH_INTERVAL
    before = sys.getswitchinterval()
    sys.setswitchinterval(GIL_SWITCH_INTERVAL)
    yield
    sys.setswitchinterval(before)


@pytest.fixture
def rig(geometry):
    """Emulated drives, a started master and its CanDrive on a private virtual bus."""
    from can_helpers import Rig
    r = Rig(geometry).start()
    yield r
    r.close()


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)
