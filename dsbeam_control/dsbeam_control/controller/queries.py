"""The controller's model queries as plain functions: what its worker process runs (no ROS).

Each takes picklable arguments and returns its answer or the refusing Outcome, never raising
for bad input.
"""

from ..error_codes import ErrorCode
from ..kinematics import KinematicsError, configuration_from_racks, make_tier, solve_ik
from .core import Outcome


def forward_kinematics(geometry, tier_name, racks, configuration):
    """(x, residual, racks, tip position, tip rotation), or the refusing Outcome (worker)."""
    try:
        tier = make_tier(tier_name)
        if racks is not None:
            est = configuration_from_racks(geometry, racks)
            x, residual = est.x, est.residual
        else:
            x, residual = configuration, 0.0
        p, rot = tier.tip_pose(geometry, x)
        return x, residual, tier.rack_lengths(geometry, x), p, rot
    except KinematicsError as exc:
        return Outcome(False, ErrorCode.INVALID_INPUT, str(exc))


def inverse_kinematics(geometry, position, direction, tier_name, seed):
    """(IKResult, its exact racks), or the refusing Outcome (worker)."""
    try:
        result = solve_ik(geometry, position, direction, tier=tier_name, seed=seed)
    except KinematicsError as exc:
        return Outcome(False, ErrorCode.INVALID_INPUT, str(exc))
    return result, make_tier('exact_3d').rack_lengths(geometry, result.x)
