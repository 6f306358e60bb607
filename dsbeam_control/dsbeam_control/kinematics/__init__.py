"""Rack-gear kinematics of the six-rack distal-stable-beam arm (no ROS inside).

Modules by concept:

- :mod:`.geometry`: the validated, immutable arm parameters (embedded default YAML);
- :mod:`.configuration`: configurations x = (L, a, b), integrals U, V, validity;
- :mod:`.racks`: configuration to rack lengths (first order, exact, adaptive), Jacobians;
- :mod:`.estimation`: rack lengths to configuration, consistency residual, encoder sensitivity;
- :mod:`.shape`: backbone and tip pose (planar closed form, 3D integration), tip Jacobians;
- :mod:`.disk_chain`: the discrete disk-chain model;
- :mod:`.disk_design`, :mod:`.disk_statics`, :mod:`.disk_terms`: the disk-resolved statics (rods
  as beams between rigid disks on rolling joints, sliding holes with clearance), planar;
- :mod:`.tiers`: named model tiers; :mod:`.ik`: inverse kinematics.

Conventions (model.md): SI units, frame dsbeam_base, rack order p0, p1, p2, c0, c1, c2.
"""

from .configuration import Configuration, check_configuration, configuration_problem
from .estimation import configuration_from_racks, encoder_sensitivity
from .geometry import RACK_NAMES, ArmGeometry
from .ik import IKResult, solve_ik, solve_ik_planar
from .racks import (
                    rack_jacobian,
                    rack_lengths_adaptive,
                    rack_lengths_batch,
                    rack_lengths_exact,
                    rack_lengths_first_order,
)
from .tiers import DEFAULT_TIER, TIER_NAMES, Tier, describe_tiers, make_tier
from .validation import ConfigurationError, GeometryError, KinematicsError

__all__ = [
    'RACK_NAMES', 'ArmGeometry', 'Configuration', 'ConfigurationError', 'DEFAULT_TIER',
    'GeometryError', 'IKResult', 'KinematicsError', 'TIER_NAMES', 'Tier',
    'check_configuration', 'configuration_from_racks', 'configuration_problem',
    'describe_tiers', 'encoder_sensitivity', 'make_tier', 'rack_jacobian',
    'rack_lengths_adaptive', 'rack_lengths_batch', 'rack_lengths_exact',
    'rack_lengths_first_order', 'solve_ik', 'solve_ik_planar',
]
